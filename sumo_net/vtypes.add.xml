<?xml version="1.0" encoding="UTF-8"?>
<!-- Vehicle types and the one route. Loaded as an additional file by every run, and by the replay
     .sumocfg that a run with an output directory writes.

     car: the other cars. A mid-size passenger car: length 4.5 m, width 1.8 m, height 1.5 m.
          Krauss car-following with sigma 0 (no random dawdling: a scenario car cruises at exactly
          its desired speed), speedFactor 1 with no deviation (the desired speed the bridge sets is
          the speed the car drives), SUMO's passenger defaults for accel 2.6 m/s^2, decel
          4.5 m/s^2, emergencyDecel 9 m/s^2, minGap 2.5 m and tau 1 s, written out here so that a
          change of SUMO's defaults does not change our traffic.
     ego: the SUMO twin of the MuJoCo ego car, same footprint as the MuJoCo chassis (4.5 m x 1.8 m).
          The bridge moves it every step with moveToXY, so its driver model never drives it; its
          size is what SUMO's drivers see and keep their gap to. -->
<additional xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/additional_file.xsd">
    <vType id="car" vClass="passenger" length="4.5" width="1.8" height="1.5" minGap="2.5"
           accel="2.6" decel="4.5" emergencyDecel="9.0" sigma="0.0" tau="1.0"
           speedFactor="1.0" speedDev="0.0" carFollowModel="Krauss" laneChangeModel="LC2013"
           color="0.2,0.4,0.9"/>
    <vType id="ego" vClass="passenger" length="4.5" width="1.8" height="1.5" minGap="2.5"
           accel="2.6" decel="4.5" emergencyDecel="9.0" sigma="0.0" tau="1.0"
           speedFactor="1.0" speedDev="0.0" carFollowModel="Krauss" laneChangeModel="LC2013"
           color="0.9,0.2,0.2"/>
    <route id="road" edges="road"/>
</additional>
