"""bevrender_ros: BEVRender cross-view localization against an aerial map, for ROS 2."""
