"""Perception: camera lane borders, lidar vehicle tracks, region occupancy.

Pure functions over arrays (numpy, OpenCV, scikit-learn for K-means); nothing
here imports a simulator, so every step is testable on synthetic data.

* :mod:`ego_sim.perception.lanes`: Canny + triangular ROI + Hough -> lane borders
  in normal form (rho, theta) (the line convention of :mod:`ego_sim.geometry.camera`).
* the lidar's three steps (the paper's Sect. 4.2, "Vehicles Speed Estimation"):
  :mod:`ego_sim.perception.points` drops ground and ego points,
  :mod:`ego_sim.perception.clusters` groups the rest into cars (K-means) -> car
  centres, :mod:`ego_sim.perception.tracking` keeps constant-velocity Kalman
  tracks, associated by :mod:`ego_sim.perception.assign` (min-cost matching).
* :mod:`ego_sim.perception.occupancy`: tracks -> the regions' occupancy.
"""
