<?xml version="1.0" encoding="UTF-8"?>
<!-- One straight one-way edge along +x: 3000 m, two lanes of 3.2 m. SUMO numbers lanes from the
     right, so lane 0 is the right lane. netconvert's default spreadType ("right") puts the lanes
     to the right of the drawn line y = 0: lane centres at y = -4.8 (lane 0) and -1.6 (lane 1).
     Code reads the lane shapes from road.net.xml and does not assume these numbers.
     speed is the legal limit [m/s] (30 m/s = 108 km/h); the scenario cars' desired speeds are
     set per vehicle below it. -->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="road" from="start" to="end" priority="1" numLanes="2" width="3.20" speed="30.0"/>
</edges>
