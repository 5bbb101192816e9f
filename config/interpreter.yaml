# interpreter node (monet_ros/nodes/interpreter.py, InterpreterParams): values equal the
# dataclass defaults. decoder_path: a decoder JSON, or "reference" for the shipped one; e.g.
# -p decoder_path:=/opt/monet/decoder.json -p checkpoint_sha256:=<sha256 of the model>.
# require_model_sha256: decisions only while /monet/model_sha256 (the monet node) announces
# the checkpoint the decoder was fitted on.
interpreter:
  ros__parameters:
    decoder_path: reference
    checkpoint_sha256: ''
    require_model_sha256: true
