<?xml version="1.0" encoding="UTF-8"?>
<!-- The three-lane road: the two-lane road's edge (same nodes, length, lane width and limit) with a
     third lane. SUMO numbers lanes from the right: lane 0 is the rightmost, lane 2 the leftmost.
     netconvert's default spreadType ("right") puts the lanes to the right of the drawn line y = 0:
     lane centres at y = -8.0, -4.8 and -1.6. Code reads the lane shapes from road_3lanes.net.xml
     and does not assume these numbers. The edge keeps the id "road", which the route in
     vtypes.add.xml names. -->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="road" from="start" to="end" priority="1" numLanes="3" width="3.20" speed="30.0"/>
</edges>
