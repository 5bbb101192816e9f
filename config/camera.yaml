# Camera node (monet_ros/nodes/camera.py); values equal CameraParams' defaults
# (test/test_node_params.py checks it). On the car the source is the D435i IR stream's device.
camera:
  ros__parameters:
    # Device index or /dev/videoN, a video file, or a folder of images.
    source: '0'
    # auto: a number or /dev/* is a device, a directory a folder, anything else a video file.
    kind: auto
    rate_hz: 15.0
    frame_id: camera
    loop: false
    wait_for_subscriber: false
    # 0 x 0 keeps the captured size.
    width: 0
    height: 0
    device_fps: 0.0
