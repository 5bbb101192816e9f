"""What a bench run measures: ``BenchSettings``, checked when made."""
import dataclasses
import typing


from monet_ros.bench.stack import STACK_CAMERAS, STACK_FORMS, STACK_NODE_SETS, STACK_VARIANTS


@dataclasses.dataclass
class BenchSettings:
    """What to measure and how often."""

    repeats: int = 5
    frames: int = 200        # timed calls per figure per repeat
    block: int = 10          # consecutive calls of one figure before the next one's turn
    warmup: int = 10
    threads: int = 1
    model: str = 'reference'  # a .pt checkpoint; its .onnx export beside it, else exported here
    calibration: str = 'sim'  # a shard directory, or 'sim'
    calibration_frames: int = 64
    eval_frames: int = 32
    seed: int = 0
    sections: tuple = ()      # names to run (empty: all)
    # The stack section: each variant runs the nodes over DDS for stack_duration seconds.
    stack_duration: float = 60.0
    stack_repeats: int = 1            # runs of every variant, in rotating order
    stack_rate_hz: float = 30.0       # the camera's rate (the D435i's 30 Hz)
    stack_variants: tuple = ()        # keys of STACK_VARIANTS (empty: all)
    stack_forms: tuple = ()           # keys of STACK_FORMS (empty: the training camera)
    stack_nodes: str = 'minimal'      # one of STACK_NODE_SETS
    stack_camera: str = 'node'        # one of STACK_CAMERAS
    stack_world: str = 'env1'
    stack_settle_s: float = 3.0       # after the first command reached the port
    stack_grace_s: float = 1.0        # after the window, for its last frames
    stack_start_timeout_s: float = 180.0
    # The nodes' ROS_DOMAIN_ID; None: a random one of 10-99 other than this shell's (a test
    # passes its worker's own, so that no other worker's nodes can share it)
    stack_domain_id: typing.Optional[int] = None

    def __post_init__(self):
        for name in ('repeats', 'frames', 'block', 'threads', 'calibration_frames',
                     'eval_frames', 'stack_repeats'):
            if int(getattr(self, name)) < 1:
                raise ValueError(f'--{name.replace("_", "-")} must be >= 1, '
                                 f'got {getattr(self, name)}')
        if int(self.warmup) < 0:
            raise ValueError(f'warmup must be >= 0, got {self.warmup}')
        for name in ('stack_duration', 'stack_rate_hz', 'stack_start_timeout_s'):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f'--{name.replace("_", "-")} must be > 0, '
                                 f'got {getattr(self, name)}')
        if self.stack_domain_id is not None and not 0 <= int(self.stack_domain_id) <= 101:
            raise ValueError(f'--stack-domain-id must be 0 to 101 (Fast DDS on loopback), got '
                             f'{self.stack_domain_id}')
        for name in ('stack_settle_s', 'stack_grace_s'):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')
        known = [v.key for v in STACK_VARIANTS]
        unknown = sorted(set(self.stack_variants) - set(known))
        if unknown:
            raise ValueError(f'unknown stack variant(s) {unknown}; variants are {known}')
        forms = [f.key for f in STACK_FORMS]
        unknown = sorted(set(self.stack_forms) - set(forms))
        if unknown:
            raise ValueError(f'unknown camera form(s) {unknown}; forms are {forms}')
        if self.stack_nodes not in STACK_NODE_SETS:
            raise ValueError(f'--stack-nodes must be one of {STACK_NODE_SETS}, '
                             f'got {self.stack_nodes!r}')
        if self.stack_camera not in STACK_CAMERAS:
            raise ValueError(f'--stack-camera must be one of {STACK_CAMERAS}, '
                             f'got {self.stack_camera!r}')
