# monet node (monet_ros/nodes/monet.py, MonetParams): values equal the dataclass defaults.
# model_path: a .pt checkpoint or .onnx export, or "reference" for the shipped model.
monet:
  ros__parameters:
    model_path: reference
    model_sha256: ''
    backend: auto
    num_threads: 1
    map_tolerance_s: 0.2
    map_buffer_size: 20
    max_frame_age_s: 0.5
    publish_saliency: true
    frame_id: base_link
