"""Perception: camera lane borders, lidar vehicle tracks, region occupancy.

Pure functions over arrays (numpy, OpenCV, scikit-learn for K-means); nothing
here imports a simulator, so every step is testable on synthetic data.

* :mod:`ego_sim.perception.lanes`: Canny + triangular ROI + Hough -> lane borders
  in normal form (rho, theta) (the line convention of :mod:`ego_sim.geometry.camera`).
* :mod:`ego_sim.perception.tracking`: drop ground and ego points, K-means
  clusters -> car centres, constant-velocity Kalman tracks.
* :mod:`ego_sim.perception.occupancy`: tracks -> the regions' occupancy.
"""
