"""The real rig: camera -> calibration -> workspace crop -> masks and parallax -> 96x54 raster -> policy
-> robot (`asciivla calibrate | perceive | deploy`). Needs OpenCV; ROS 2 and robot SDKs are imported
only by the adapters that use them."""
