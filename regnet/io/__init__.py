"""Data in and out: point clouds, depth and images (:mod:`.clouds`), captures from arrays (:mod:`.frame`), ROS
bags (:mod:`.bag`), the grasp JSON (:mod:`.grasps`), the saved views of executed candidates (:mod:`.executed`), the open3d loader (:mod:`.open3d_loader`) and synthetic
test captures (:mod:`.synthetic`) and the client of regnet-serve (:mod:`.serve_client`). Numpy; imports only :mod:`regnet.core` and :mod:`regnet.geometry`."""
