# Overlay: the stack on an Intel RealSense D435i, through realsense-ros's own topics.
#
#   monet-ros up robot --overlay config/realsense_d435i.yaml --overlay config/hokuyo_ust20lx.yaml \
#       --param pose.map_file=$HOME/maps/track.yaml \
#       --param topology_map.graph_file=$HOME/maps/track_graph.geojson
#
# `up` does not start its own camera node: the driver publishes the camera, and every node's
# camera/image_raw and camera/camera_info are remapped onto the stream named by up.camera_topic
# below and the CameraInfo beside it (monet_ros/bringup/inputs.py, robot_setup). The same overlay with
# `up replay BAG` picks that stream in a bag recorded on the car.
#
# Which stream: infra1, 848x480 mono8 at 30 Hz (recommended). The model was trained on the
# simulator's camera, which is the D435i's infrared view: grey, 87 deg horizontal field of view
# (monet_ros/sensors/camera_input.py has the rule and the figures). infra1 at 848x480 is that
# field of view (87 x 56.5 deg): the whole frame maps onto the training view with nothing
# extrapolated, and it is already grey (no colour-to-grey step). A frame is 407 KB, within Fast
# DDS's default 512 KiB shared-memory segment. 30 Hz is the driver's rate at this size; monet
# decides on the newest frame (drop-oldest, about 3 ms a frame on the car's CPU), so a faster
# camera costs nothing but the copies.
#
# Emitter off (depth_module.emitter_enabled:=0). With the IR projector on, its dot pattern is
# in every infrared frame, and in none of the training images (the simulator renders plain
# walls and floors): the model would see a texture it never learnt. Off costs only depth
# quality, and the stack does not use depth.
#
# Start the driver beside `up robot` (realsense-ros 4.5x on Jazzy, ros-jazzy-realsense2-camera;
# camera_namespace and camera_name are both 'camera', hence /camera/camera/...):
#
#   ros2 launch realsense2_camera rs_launch.py enable_infra1:=true enable_infra2:=false \
#       enable_color:=false enable_depth:=false depth_module.infra_profile:=848x480x30 \
#       depth_module.emitter_enabled:=0
#
# It publishes /camera/camera/infra1/image_rect_raw (sensor_msgs/Image, mono8, frame
# camera_infra1_optical_frame) and /camera/camera/infra1/camera_info, and camera_link -> the
# optical frames on /tf_static. realsense-ros 4.54 and older call the profile
# depth_module.profile:=848x480x30.
#
# Colour instead: 1280x720 rgb8 at 30 Hz, 69 x 42 deg. It still covers the model's crop (66 x 39
# deg), is turned grey by ITU-R 601 luma, and is not the infrared view the model was trained on
# (other brightness, other textures): use it where infrared cannot see (sunlight swamps it
# outdoors). Its 2.6 MiB frames do not fit Fast DDS's default shared-memory segment: over UDP
# the monet node (a best-effort subscriber) received 1 frame in 15 on loopback, so export
# FASTRTPS_DEFAULT_PROFILES_FILE=config/fastdds_shm.xml (4 MiB segments) for the driver and
# `up` alike (up replay sets it itself for such a bag), or take image_transport's jpeg stream:
#
#   ros2 launch realsense2_camera rs_launch.py enable_color:=true enable_depth:=false \
#       rgb_camera.color_profile:=1280x720x30
#   monet-ros up robot --overlay config/realsense_d435i.yaml \
#       --camera-topic /camera/camera/color/image_raw ...
#   (or --camera-topic /camera/camera/color/image_raw/compressed, with
#   ros-jazzy-compressed-image-transport installed for the driver: monet then decodes jpeg)
up:
  ros__parameters:
    # The driver's image topic (a name ending in /compressed: sensor_msgs/CompressedImage); its
    # CameraInfo is image_transport's name beside it, /camera/camera/infra1/camera_info.
    camera_topic: /camera/camera/infra1/image_rect_raw
pose:
  ros__parameters:
    # realsense-ros hangs its optical frames on camera_link (x forward, not an optical frame);
    # pose publishes base_link -> camera_link from camera_x_m, ... so the driver's frames join
    # the car's tree. Measure the camera's place on the car and set camera_x_m, camera_y_m,
    # camera_z_m (and the angles) here.
    camera_frame_id: camera_link
    camera_optical: false
