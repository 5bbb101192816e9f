"""The serial bridge's decisions without ROS: what to send to the board, every tick, and why.

The node feeds commands, the human override (teleop) and arm requests in and calls ``poll()``
(or runs ``run()`` in a thread); BridgeCore sends one frame per tick at a fixed rate through a
link (SerialLink, or none at all in dry-run) and keeps what the board reports for /rc/command,
/vehicle/mode and /diagnostics. The clock is injectable so every timeout is testable.

Nothing drives unless the bridge is armed (``arm_on_start`` or ``arm()``): the model's commands
and teleop alike, each only while fresh by arrival and by stamp; teleop wins over the model.
Only the RC transmitter, which the board itself switches to, needs no arming. Two more things
keep the board disarmed whatever the arming says:

- another board: the first HELLO pins the board's ``board_id`` (or ``BridgeConfig.board_id``
  does); a HELLO with another id disarms the bridge, and only an ``arm()`` that comes after it
  accepts that board (and pins it instead);
- a conflict on the ROS graph that the node reports (``set_conflict``: a second publisher of
  the command topic, a second bridge): DISARM while it lasts; it lifts when the node clears it.

``send_now()`` (the node calls it when a new command arrives, with ``send_on_command``) writes
that command at once, through the same decision as a tick, instead of leaving it to wait for
the next tick; it sends only a model COMMAND and never replaces the fixed-rate ticks.
"""
from dataclasses import dataclass, field
import math
import threading
import time
from typing import Optional

from monet_ros.configio import field_internal as _internal, field_param as _param
from . import protocol
# The one command-validity rule (vehicle/command.py); tests import it from here too.
from .command import classify_values
from .link import LinkConfig, LinkState
from .protocol import Mode

# What keeps a bridge from arming whatever its arming says, besides another board: the node's
# graph check ('graph_pending' until its first look at the graph, then a second publisher of
# the command topic or a second bridge on it).
CONFLICTS = ('graph_pending', 'second_publisher', 'second_bridge')
# Why a tick sent neutral (or nothing); 'ok' means the selected command went out as it was.
# 'stale' is by arrival (command_timeout_s); 'stale_stamp' and 'future_stamp' are by the
# command's header stamp against the node clock (max_command_age_s), the 'override_' ones the
# same for teleop. 'board_mismatch': the board on the port is not the pinned one.
REASONS = ('ok', 'not_armed', 'no_command', 'stale', 'stale_stamp', 'future_stamp',
           'non_finite', 'out_of_range', 'override_stale_stamp', 'override_future_stamp',
           'override_non_finite', 'override_out_of_range', 'not_ready', 'board_not_armed',
           'rc_override', 'board_mismatch') + CONFLICTS
BOARD_ID_MAX = 0xFFFFFFFF


@dataclass
class BridgeConfig:
    """The bridge's rates and timeouts (docs/protocol.md, sections 7 and 9) and its port.

    The serial_bridge node declares every field but ``link`` as a parameter of the same name
    (and LinkConfig's on its own): the defaults, descriptions and ranges here are the
    parameters' own.
    """

    # Never open a port: decisions are computed and counted, zero bytes are written (replay).
    dry_run: bool = field(default=False, metadata=_param(
        'Never open a port: decisions are computed and counted, zero bytes written (replay)'))
    arm_on_start: bool = field(default=False, metadata=_param(
        'Let /monet/command and /teleop/command drive from the start (else publish true on '
        '/vehicle/arm)'))
    # The board_id (HELLO) of the only board this bridge arms; 0: the first HELLO's.
    board_id: int = field(default=0, metadata=_param(
        "Arm only the board whose HELLO has this board_id (its EEPROM id); 0: the first HELLO's. "
        'Another board is sent DISARM until true on /vehicle/arm arrives after it appeared',
        (0, BOARD_ID_MAX)))
    rate_hz: float = field(default=50.0, metadata=_param(
        'Frames per second sent to the board, whether or not the command changed',
        (1.0, 500.0)))
    # Write a new model command at once (``send_now``) besides the fixed-rate ticks.
    send_on_command: bool = field(default=True, metadata=_param(
        'Also write each new /monet/command at once, through the checks of a tick, instead of '
        'at the next tick (up to 1/rate_hz later); the fixed-rate ticks go on'))
    command_timeout_s: float = field(default=0.2, metadata=_param(
        'A /monet/command older than this is stale: neutral is sent', (0.01, 5.0)))
    # A command whose stamp (the camera frame it was computed from) is further than this from
    # the node clock, in the past or in the future, drives neutral. The monet node refuses
    # frames older than its max_frame_age_s (0.5 s): a command may not outlive its frame's limit.
    max_command_age_s: float = field(default=0.5, metadata=_param(
        'A /monet/command or /teleop/command whose header stamp is further than this from the '
        'node clock (sim time with use_sim_time), in the past or the future, drives neutral '
        '(the monet node refuses frames older than its max_frame_age_s, 0.5 s)', (0.01, 10.0)))
    override_timeout_s: float = field(default=0.2, metadata=_param(
        'A /teleop/command newer than this wins over /monet/command (while armed)',
        (0.01, 5.0)))
    # STATUS comes at 20 Hz; older than this, the host no longer knows the board's mode.
    status_timeout_s: float = field(default=0.5, metadata=_param(
        'A board STATUS older than this leaves the board mode unknown', (0.05, 10.0)))
    link: LinkConfig = field(default_factory=LinkConfig, metadata=_internal(
        'the port and its timeouts: the serial_bridge node declares LinkConfig on its own'))

    def __post_init__(self):
        for name in ('rate_hz', 'command_timeout_s', 'override_timeout_s', 'status_timeout_s',
                     'max_command_age_s'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'bridge.{name} must be a finite number > 0, got {value!r}')
        board_id = self.board_id
        if (not isinstance(board_id, int) or isinstance(board_id, bool)
                or not 0 <= board_id <= BOARD_ID_MAX):
            raise ValueError(f'bridge.board_id must be an integer in [0, {BOARD_ID_MAX:#x}] '
                             f'(0: learn it from the first HELLO), got {board_id!r}')

    def stamp_verdict(self, stamp_age_s):
        """'ok', 'stale_stamp' or 'future_stamp' for a stamp this old, s, by max_command_age_s.

        The one stamp rule of the bridge: the node judges a command by it on arrival (its
        counters and diagnostics), the core on every tick (what drives).
        """
        return stamp_verdict(stamp_age_s, self.max_command_age_s)


@dataclass(frozen=True)
class Decision:
    """One tick: the frame chosen, the normalised values it carries, where they came from."""

    t: float
    action: str  # 'command', 'arm', 'disarm', 'heartbeat' or 'none' (link not ready)
    steering: float
    throttle: float
    source: str  # 'model', 'override' or 'neutral'
    reason: str  # one of REASONS
    sent: bool
    board_mode: Optional[Mode] = None  # the board's mode this decision relied on
    # The ``tag`` given to set_command with the model command this frame carries (None when
    # it carries none): the node tags a command with its camera stamp to trace it.
    tag: object = None
    immediate: bool = False  # sent by send_now, not by a tick

    @property
    def is_neutral(self):
        """Whether this tick commands nothing but neutral."""
        return self.steering == 0.0 and self.throttle == 0.0


@dataclass(frozen=True)
class RcReading:
    """The RC receiver as the board last reported it; normalised values are None without signal.

    Normalised like commands (steering + = left), undoing the board's channel reversal.
    """

    steering: Optional[float]
    throttle: Optional[float]
    steering_us: int
    throttle_us: int
    stamp: float


@dataclass
class _Input:
    steering: float
    throttle: float
    t: float
    # Age of the command's header stamp when it arrived, s (negative: stamped in the future);
    # None: not judged by stamp.
    stamp_age_s: Optional[float] = None
    tag: object = None


def stamp_verdict(stamp_age_s, max_age_s):
    """'ok', 'stale_stamp' or 'future_stamp' for a stamp ``stamp_age_s`` old (None: 'ok')."""
    if stamp_age_s is None:
        return 'ok'
    if not math.isfinite(stamp_age_s) or stamp_age_s > max_age_s:
        return 'stale_stamp'
    if stamp_age_s < -max_age_s:
        return 'future_stamp'
    return 'ok'


class BridgeCore:
    """The bridge's logic: one frame per tick, chosen from the inputs and the board's reports.

    Inputs and board frames may come from any thread; ``poll`` and ``tick`` from one thread
    only (a timer or ``run``).

    Pass ``link=None`` with ``cfg.dry_run`` for replay: there is then no port object at all.
    A link is anything with ``ready``, ``send(message) -> bool`` and settable ``on_frame`` and
    ``on_state`` callbacks (SerialLink, or a fake in tests).
    """

    def __init__(self, cfg=None, *, link=None, clock=time.monotonic):
        self.cfg = cfg or BridgeConfig()
        if self.cfg.dry_run and link is not None:
            raise ValueError('dry-run bridge must not be given a link: dry-run never has a port')
        if not self.cfg.dry_run and link is None:
            raise ValueError('a bridge that is not dry-run needs a link (or set dry_run)')
        self.link = link
        self.clock = clock
        self.period = 1.0 / self.cfg.rate_hz
        self._lock = threading.Lock()
        self._command = None
        self._override = None
        self._override_active = False
        self._armed = bool(self.cfg.arm_on_start)
        # The only board this bridge arms (None: the next HELLO's), and the id of another board
        # that said HELLO since (None: the pinned board is the one there, or none is).
        self._pinned_board_id = self.cfg.board_id or None
        self._foreign_board_id = None
        self._conflict = None
        # Session in which the board was last seen ARMED (None: not since arm() or a HELLO).
        self._board_armed_session = None
        self._status = None
        self._status_t = None
        self._hello = None
        self._t0 = None
        self._k = 0
        self.board_session = 0
        self.last_decision = None
        self.counters = {
            'ticks': 0, 'ticks_skipped': 0, 'frames_sent': 0, 'send_failures': 0,
            'hellos': 0, 'status_rx': 0, 'override_ticks': 0, 'override_releases': 0,
            'rc_override_releases': 0,
            'link_state_changes': 0, 'immediate_frames': 0,
            'board_mismatches': 0, 'boards_accepted': 0, 'conflicts': 0,
        }
        self.actions = dict.fromkeys(('command', 'arm', 'disarm', 'heartbeat', 'none'), 0)
        self.reasons = dict.fromkeys(REASONS, 0)
        if link is not None:
            link.on_frame = self.handle_frame
            link.on_state = self.handle_link_state

    @classmethod
    def from_config(cls, cfg, *, clock=time.monotonic):
        """Build a bridge with a SerialLink on ``cfg.link.port``, or with no port in dry-run."""
        if cfg.dry_run:
            return cls(cfg, link=None, clock=clock)
        from .link import SerialLink
        return cls(cfg, link=SerialLink(cfg.link, clock=clock), clock=clock)

    # ------------------------------------------------------------ lifecycle

    def start(self):
        """Open the port (if any); PortBusyError propagates with the port's name."""
        if self.link is not None:
            self.link.start()
        return self

    def stop(self):
        """Close the port (if any)."""
        if self.link is not None:
            self.link.stop()

    @property
    def port_opened(self):
        """Whether this bridge has a port at all (False, by construction, in dry-run)."""
        return self.link is not None

    @property
    def bytes_written(self):
        """Bytes written to the port so far (always 0 in dry-run)."""
        if self.link is None:
            return 0
        stats = getattr(self.link, 'counters', {})
        return int(stats.get('bytes_tx', 0))

    # ------------------------------------------------------------ inputs

    def set_command(self, steering, throttle, t=None, stamp_age_s=None, tag=None):
        """Take the model command (normalised, + = left/forward) received at clock time ``t``.

        ``stamp_age_s`` is how old the command's header stamp was when it arrived (node clock
        minus stamp; negative if stamped in the future). The command then drives only while
        that age, advanced by the time since arrival, stays within ``max_command_age_s``.
        ``tag`` comes back in the Decision of every frame that carries this command.
        """
        with self._lock:
            self._command = _Input(steering, throttle, self.clock() if t is None else t,
                                   stamp_age_s, tag)

    def stamp_verdict(self, stamp_age_s):
        """'ok', 'stale_stamp' or 'future_stamp' for a command whose stamp is this old, s."""
        return self.cfg.stamp_verdict(stamp_age_s)

    def set_override(self, steering, throttle, t=None, stamp_age_s=None):
        """Take the teleop command received at ``t``, its stamp ``stamp_age_s`` old on arrival.

        While it is fresh (``override_timeout_s`` by arrival, ``max_command_age_s`` by stamp,
        as ``set_command``) and the bridge is armed, it wins over the model's command.
        """
        with self._lock:
            self._override = _Input(steering, throttle, self.clock() if t is None else t,
                                    stamp_age_s)

    def arm(self):
        """Allow commands to drive (the board still arms only after HELLO).

        Return the board_id of the board this arm accepts in place of the pinned one (another
        board said HELLO before this call), else None.
        """
        with self._lock:
            self._armed = True
            self._board_armed_session = None
            accepted = self._foreign_board_id
            if accepted is not None:
                # Only an arm that came after the other board appeared accepts it.
                self._pinned_board_id = accepted
                self._foreign_board_id = None
                self.counters['boards_accepted'] += 1
            return accepted

    def disarm(self):
        """Send neutral from the next tick on and disarm the board."""
        with self._lock:
            self._armed = False

    @property
    def armed(self):
        """Whether commands (the model's, teleop) are allowed to drive."""
        return self._armed

    def set_conflict(self, conflict):
        """Keep the board disarmed for ``conflict`` (one of CONFLICTS) until it is None again.

        The arming is kept: once the conflict is gone an armed bridge arms the board again.
        """
        if conflict is not None and conflict not in CONFLICTS:
            raise ValueError(f'unknown conflict {conflict!r} (one of {", ".join(CONFLICTS)})')
        with self._lock:
            if conflict is not None and conflict != self._conflict:
                self.counters['conflicts'] += conflict != 'graph_pending'
            self._conflict = conflict

    @property
    def conflict(self):
        """The conflict that keeps the board disarmed (one of CONFLICTS), or None."""
        return self._conflict

    @property
    def pinned_board_id(self):
        """The board_id of the only board this bridge arms (None: not known yet)."""
        return self._pinned_board_id

    @property
    def board_mismatch(self):
        """The board_id of another board that said HELLO and was not accepted yet, or None."""
        return self._foreign_board_id

    # ------------------------------------------------------------ what the board says

    def handle_frame(self, frame):
        """Take in a frame from the board (the link's ``on_frame``)."""
        now = self.clock()
        with self._lock:
            if frame.type is protocol.FrameType.HELLO:
                # A new board session: it is disarmed, and what it said before is void.
                self._hello = frame.message
                self._check_board(frame.message.board_id)
                self._status = None
                self._status_t = None
                self._board_armed_session = None
                self.board_session += 1
                self.counters['hellos'] += 1
            elif frame.type is protocol.FrameType.STATUS:
                self._status = frame.message
                self._status_t = now
                self.counters['status_rx'] += 1

    def _check_board(self, board_id):
        """Pin the first board, or note another one; called with the lock held."""
        if self._pinned_board_id is None:
            self._pinned_board_id = board_id
        elif board_id == self._pinned_board_id:
            self._foreign_board_id = None
        else:
            # Another board on the port (a pty taken by another simulator, a swapped cable):
            # an arm given for the pinned board is not one for this board.
            if board_id != self._foreign_board_id:
                self.counters['board_mismatches'] += 1
            self._foreign_board_id = board_id
            self._armed = False

    def handle_link_state(self, state):
        """Take in a link state change (``on_state``): leaving READY forgets the board's mode."""
        with self._lock:
            self.counters['link_state_changes'] += 1
            if state is not LinkState.READY:
                self._status = None
                self._status_t = None

    def _fresh_status(self, now):
        if self._status is None or now - self._status_t > self.cfg.status_timeout_s:
            return None
        return self._status

    def board_mode(self):
        """Return the board's Mode from a fresh STATUS, or None if there is none."""
        with self._lock:
            status = self._fresh_status(self.clock())
            return None if status is None else status.mode

    def board_status(self):
        """Return the last fresh STATUS message, or None."""
        with self._lock:
            return self._fresh_status(self.clock())

    def vehicle_mode(self):
        """'dry_run', 'disconnected', 'unknown' or the board's mode name (for /vehicle/mode)."""
        if self.link is None:
            return 'dry_run'
        if not self.link.ready:
            return 'disconnected'
        mode = self.board_mode()
        return 'unknown' if mode is None else mode.name.lower()

    def rc_reading(self):
        """Return the RC receiver reading from a fresh STATUS (for /rc/command), or None."""
        with self._lock:
            status = self._fresh_status(self.clock())
            if status is None:
                return None
            flags = self._hello.flags if self._hello is not None else 0
            return RcReading(
                steering=protocol.us_to_normalised(
                    status.rc_steering_us,
                    reversed_=bool(flags & protocol.FLAG_STEERING_REVERSED)),
                throttle=protocol.us_to_normalised(
                    status.rc_throttle_us,
                    reversed_=bool(flags & protocol.FLAG_THROTTLE_REVERSED)),
                steering_us=status.rc_steering_us, throttle_us=status.rc_throttle_us,
                stamp=self._status_t)

    @property
    def hello(self):
        """The board's last HELLO (firmware version, board id, reset cause), or None."""
        return self._hello

    # ------------------------------------------------------------ the tick

    def _blocked(self):
        """Return why the board must stay disarmed whatever the arming, or None (lock held)."""
        if self._foreign_board_id is not None:
            return 'board_mismatch'
        return self._conflict

    def _stamp_reason(self, inp, now):
        """Return the stamp verdict of a held input at ``now``: its age on arrival, advanced since.

        An input stamped further in the future than max_command_age_s on arrival stays refused
        ('future_stamp') however long it is held: its clock is that far off, and waiting would
        otherwise bring its age back within the limit and let it drive (docs/safety.md).
        """
        if inp.stamp_age_s is None:
            return 'ok'
        if self.stamp_verdict(inp.stamp_age_s) == 'future_stamp':
            return 'future_stamp'
        return self.stamp_verdict(inp.stamp_age_s + (now - inp.t))

    def _select(self, now):
        """(steering, throttle, source, reason) for this tick; called with the lock held."""
        blocked = self._blocked()
        if blocked is not None:
            return 0.0, 0.0, 'neutral', blocked
        ov = self._override
        if ov is not None and now - ov.t <= self.cfg.override_timeout_s:
            if not self._armed:
                # Teleop under the model's rule: unarmed it never arms the board.
                return 0.0, 0.0, 'neutral', 'not_armed'
            self._override_active = True
            verdict = self._stamp_reason(ov, now)
            if verdict != 'ok':
                return 0.0, 0.0, 'neutral', 'override_' + verdict
            verdict = classify_values(ov.steering, ov.throttle)
            if verdict == 'ok':
                return float(ov.steering), float(ov.throttle), 'override', 'ok'
            return 0.0, 0.0, 'neutral', 'override_' + verdict
        if self._override_active:
            # The human let go: autonomy does not resume by itself, someone must arm() again.
            self._override_active = False
            self._armed = False
            self.counters['override_releases'] += 1
        if not self._armed:
            return 0.0, 0.0, 'neutral', 'not_armed'
        cmd = self._command
        if cmd is None:
            return 0.0, 0.0, 'neutral', 'no_command'
        if now - cmd.t > self.cfg.command_timeout_s:
            return 0.0, 0.0, 'neutral', 'stale'
        verdict = self._stamp_reason(cmd, now)
        if verdict != 'ok':
            return 0.0, 0.0, 'neutral', verdict
        verdict = classify_values(cmd.steering, cmd.throttle)
        if verdict != 'ok':
            return 0.0, 0.0, 'neutral', verdict
        return float(cmd.steering), float(cmd.throttle), 'model', 'ok'

    def tick(self):
        """Decide and send one frame now; return the Decision."""
        return self._decide_and_send(self.clock(), immediate=False)

    def send_now(self):
        """Send the model's command now if a tick now would send it; return the Decision or None.

        The decision is the tick's own (``_select``, ``_frame_for``: armed, fresh by arrival and
        by stamp, valid values, board ARMED), so no check is skipped; anything but a model
        COMMAND (neutral, ARM, DISARM, HEARTBEAT, an override) is left to the fixed-rate tick
        and nothing is sent. Not counted as a tick (``immediate_frames`` counts these frames).
        """
        if not self.cfg.send_on_command:
            return None
        return self._decide_and_send(self.clock(), immediate=True)

    def _decide_and_send(self, now, *, immediate):
        with self._lock:
            steering, throttle, source, reason = self._select(now)
            blocked = self._blocked() is not None
            want_board_armed = self._armed and not blocked
            mode = None
            if self.link is None:
                action, message = 'command', None
            elif not self.link.ready:
                action, message = 'none', None
                steering, throttle, source, reason = 0.0, 0.0, 'neutral', 'not_ready'
            else:
                status = self._fresh_status(now)
                mode = None if status is None else status.mode
                session = self._hello.session if self._hello is not None else 0
                if mode is Mode.ARMED:
                    self._board_armed_session = session
                elif self._armed and (
                        mode is Mode.RC_OVERRIDE
                        or (mode is Mode.DISARMED and not blocked
                            and self._board_armed_session == session)):
                    # The human has the car (RC_OVERRIDE, in whatever board session: a host
                    # stall during the override starts a new one, and its hand-back's DISARMED
                    # then re-armed the board, test_firmware_sim on a loaded machine), or the
                    # board left ARMED in this session without a DISARM from us: the human took
                    # it with the RC switch and we saw no STATUS of it. Handing back never
                    # resumes autonomy: arm() must be called again (docs/safety.md).
                    self._armed = False
                    want_board_armed = False
                    self.counters['rc_override_releases'] += 1
                if blocked:
                    # The board is disarmed by our own DISARM: not a hand-back when it says so.
                    self._board_armed_session = None
                action, message = self._frame_for(mode, want_board_armed, steering, throttle,
                                                  session)
                if action != 'command' and reason == 'ok':
                    steering, throttle, source = 0.0, 0.0, 'neutral'
                    reason = 'rc_override' if mode is Mode.RC_OVERRIDE else 'board_not_armed'
            if immediate and not (source == 'model' and action == 'command'
                                  and message is not None):
                return None
            tag = self._command.tag if source == 'model' and action == 'command' else None
            if immediate:
                self.counters['immediate_frames'] += 1
            else:
                self.counters['ticks'] += 1
                self.actions[action] += 1
                self.reasons[reason] += 1
                if source == 'override':
                    self.counters['override_ticks'] += 1
        # Written outside the lock: a slow write must not hold up frames arriving from the board.
        sent = message is not None and self.link.send(message)
        with self._lock:
            if sent:
                self.counters['frames_sent'] += 1
            elif message is not None:
                self.counters['send_failures'] += 1
            decision = Decision(t=now, action=action, steering=steering, throttle=throttle,
                                source=source, reason=reason, sent=bool(sent), board_mode=mode,
                                tag=tag, immediate=immediate)
            self.last_decision = decision
        return decision

    @staticmethod
    def _frame_for(mode, want_board_armed, steering, throttle, session):
        if not want_board_armed:
            # DISARM until the board says it is disarmed: while it is armed, in failsafe after
            # a gap, or its STATUS is stale (a busy host, the ticks before the port closes). A
            # heartbeat once it is disarmed, or while the human has it (RC override).
            if mode not in (Mode.DISARMED, Mode.RC_OVERRIDE):
                return 'disarm', protocol.Disarm()
            return 'heartbeat', protocol.Heartbeat()
        if mode is Mode.ARMED:
            return 'command', protocol.Command.from_normalised(steering, throttle)
        if mode is Mode.RC_OVERRIDE:
            return 'heartbeat', protocol.Heartbeat()
        # Disarmed, failsafe or not yet reported: ask to arm; the board needs N more frames.
        # ARM echoes the session of the board's last HELLO (docs/protocol.md, section 6).
        return 'arm', protocol.Arm(session=session)

    def poll(self):
        """Tick if a tick is due on the fixed-rate schedule; return the Decision or None.

        Ticks fall on ``t0 + k / rate_hz``. A caller that falls behind skips the missed ticks
        (counted in ``ticks_skipped``) instead of sending a burst.
        """
        now = self.clock()
        if self._t0 is None:
            self._t0 = now
        due = self._t0 + self._k * self.period
        if now < due:
            return None
        decision = self.tick()
        # max(): float rounding must never schedule the tick just taken a second time.
        k_now = max(self._k, int((now - self._t0) / self.period))
        self.counters['ticks_skipped'] += k_now - self._k
        self._k = k_now + 1
        return decision

    def next_due(self):
        """Clock time of the next scheduled tick (None before the first poll)."""
        if self._t0 is None:
            return None
        return self._t0 + self._k * self.period

    def run(self, stop_event):
        """Poll on the real clock until ``stop_event`` is set (the bridge's own thread)."""
        while not stop_event.is_set():
            self.poll()
            due = self.next_due()
            stop_event.wait(max(0.0, min(self.period, due - self.clock())))

    # ------------------------------------------------------------ diagnostics

    def snapshot(self):
        """Counters, reasons, link stats and the board's state as one flat dict."""
        with self._lock:
            out = dict(self.counters)
            out.update({f'action_{k}': v for k, v in self.actions.items()})
            out.update({f'neutral_{k}': v for k, v in self.reasons.items() if k != 'ok'})
            out['armed'] = self._armed
            out['board_session'] = self.board_session
            pinned, foreign = self._pinned_board_id, self._foreign_board_id
            out['pinned_board_id'] = 'learning' if pinned is None else f'0x{pinned:08x}'
            out['foreign_board_id'] = '' if foreign is None else f'0x{foreign:08x}'
            out['conflict'] = self._conflict or ''
            if self._hello is not None:
                out['firmware_version'] = self._hello.firmware_version
                out['board_id'] = f'0x{self._hello.board_id:08x}'
                out['reset_cause'] = self._hello.reset_cause.name.lower()
        out['vehicle_mode'] = self.vehicle_mode()
        out['dry_run'] = self.link is None
        out['bytes_written'] = self.bytes_written
        if self.link is not None and hasattr(self.link, 'stats'):
            out.update({f'link_{k}': v for k, v in self.link.stats().items()})
        return out
