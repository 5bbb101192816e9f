"""Build and run the Nano firmware for the tests: the C core as a host library, the sketch for
the Nano (make firmware), and the simavr harness (firmware/sim/monet_sim.c) that runs the .elf
with its UART on a pty. Everything is built into temporary or git-ignored folders.

Missing tools are a failure with the one command that installs them, never a skip: ``make
test`` installs them first (tools/install_firmware_deps.sh).
"""
import ctypes
import os
import pathlib
import queue
import re
import shutil
import subprocess
import threading
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / 'firmware'
CORE_SOURCES = [FIRMWARE / 'monet_nano' / 'monet_proto.c',
                FIRMWARE / 'monet_nano' / 'monet_core.c', FIRMWARE / 'host' / 'monet_host.c']
DEPS = ROOT / 'tools' / 'install_firmware_deps.sh'


def require_tools():
    """Fail (not skip) with the install command when a firmware package is missing."""
    proc = subprocess.run(['bash', str(DEPS)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.fail(proc.stderr.strip() or proc.stdout.strip(), pytrace=False)


def run(cmd, **kwargs):
    """Run a build command; fail the test with its output if it fails."""
    proc = subprocess.run(cmd, capture_output=True, text=True, **kwargs)
    if proc.returncode != 0:
        pytest.fail(f'{" ".join(map(str, cmd))} failed:\n{proc.stdout}\n{proc.stderr}',
                    pytrace=False)
    return proc


def build_core(out_dir, *, session_echo=True):
    """Compile the C core with the system C compiler into a shared library; return its CDLL."""
    cc = shutil.which('cc') or shutil.which('gcc')
    if cc is None:
        pytest.fail('no C compiler: run apt-get install -y gcc', pytrace=False)
    lib = pathlib.Path(out_dir) / 'libmonet_core.so'
    run([cc, '-std=c11', '-O2', '-Wall', '-Wextra', '-Wconversion', '-Werror', '-shared',
         '-fPIC', f'-DMONET_SESSION_ECHO={int(session_echo)}', '-o', str(lib),
         *map(str, CORE_SOURCES)])
    dll = ctypes.CDLL(str(lib))
    u8p = ctypes.POINTER(ctypes.c_uint8)
    u32p = ctypes.POINTER(ctypes.c_uint32)
    sigs = {
        'monet_crc16': (ctypes.c_uint16, [u8p, ctypes.c_size_t]),
        'monet_cobs_encode': (ctypes.c_size_t, [u8p, ctypes.c_size_t, u8p]),
        'monet_cobs_decode': (ctypes.c_int, [u8p, ctypes.c_size_t, u8p]),
        'monet_payload_len': (ctypes.c_uint8, [ctypes.c_uint8]),
        'monet_encode': (ctypes.c_uint8, [ctypes.c_uint8, ctypes.c_uint16, u32p, u8p]),
        'monet_decode': (ctypes.c_uint8, [u8p, ctypes.c_uint8, ctypes.c_uint8, u8p,
                                          ctypes.POINTER(ctypes.c_uint16), u32p]),
        'monet_command_to_us': (ctypes.c_uint16, [ctypes.c_int16, ctypes.c_uint8]),
        'mh_new': (ctypes.c_void_p, []),
        'mh_free': (None, [ctypes.c_void_p]),
        'mh_init': (None, [ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint16, ctypes.c_uint32,
                           ctypes.c_uint16, ctypes.c_uint8, ctypes.c_uint16, ctypes.c_uint8,
                           ctypes.c_uint8, ctypes.c_uint32]),
        'mh_rx': (None, [ctypes.c_void_p, u8p, ctypes.c_uint32, ctypes.c_uint32]),
        'mh_set_rc': (None, [ctypes.c_void_p, ctypes.c_uint16, ctypes.c_uint16,
                             ctypes.c_uint16]),
        'mh_step': (ctypes.c_uint32, [ctypes.c_void_p, ctypes.c_uint32, u8p]),
        'mh_state': (None, [ctypes.c_void_p, u32p]),
        'mh_flips': (None, [u8p, ctypes.c_uint32, u32p]),
    }
    for name, (restype, argtypes) in sigs.items():
        fn = getattr(dll, name)
        fn.restype = restype
        fn.argtypes = argtypes
    return dll


def u8_array(data):
    """A ctypes uint8 array holding ``data`` (at least one byte long)."""
    data = bytes(data)
    return (ctypes.c_uint8 * max(1, len(data)))(*data)


def build_firmware(obj_dir):
    """``make firmware`` into ``obj_dir``; return (elf, hex, avr-size output)."""
    obj_dir = pathlib.Path(obj_dir)
    run(['make', '-s', 'firmware', f'OBJDIR={obj_dir}'], cwd=ROOT)
    elf, hexfile = obj_dir / 'monet_nano.elf', obj_dir / 'monet_nano.hex'
    size = run(['avr-size', '--format=avr', '--mcu=atmega328p', str(elf)]).stdout
    return elf, hexfile, size


def build_sim(out_dir):
    """Compile the simavr harness against libsimavr; return its path."""
    exe = pathlib.Path(out_dir) / 'monet_sim'
    run(['cc', '-std=gnu11', '-O2', '-Wall', '-Wextra', '-Werror', '-o', str(exe),
         str(FIRMWARE / 'sim' / 'monet_sim.c'), '-lsimavr', '-lutil'])
    return exe


_EVENT = re.compile(r'^(READY|PLUG|UNPLUG|OPEN|CLOSE|RESET|TX|RX|PWM|PULSE|TIMER1|END|CRASH)'
                    r'(?: (.*))?$')


class SimBoard:
    """The emulated Nano: monet_sim running the .elf; events as (kind, t_us, fields)."""

    def __init__(self, sim_exe, elf, link):
        self.link = str(link)
        self.cmd = [str(sim_exe), str(elf), self.link]
        self.proc = None
        self.events = []
        self._lock = threading.Lock()
        self._lines = queue.Queue()
        self._reader = None
        self.pty = None

    def __enter__(self):
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     start_new_session=True)
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()
        ready = self.wait_event(lambda e: e[0] == 'READY', 20.0)
        assert ready is not None, self.output()
        self.pty = ready[2][0]
        return self

    def _drain(self):
        for line in self.proc.stdout:
            m = _EVENT.match(line.strip())
            if not m:
                continue
            kind, rest = m.group(1), (m.group(2) or '').split()
            if kind == 'READY':
                event = (kind, 0, rest)
            else:
                event = (kind, int(rest[0]) if rest else 0, rest[1:])
            with self._lock:
                self.events.append(event)

    def output(self):
        """The events so far, as text (for assertion messages)."""
        with self._lock:
            return '\n'.join(f'{k} {t} {" ".join(f)}' for k, t, f in self.events[-60:])

    def snapshot(self):
        """A copy of the events so far."""
        with self._lock:
            return list(self.events)

    def wait_event(self, predicate, timeout, start=0):
        """Wait until an event from index ``start`` on satisfies ``predicate``; return it."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                for e in self.events[start:]:
                    if predicate(e):
                        return e
            if time.monotonic() > deadline or (self.proc.poll() is not None):
                return None
            time.sleep(0.01)

    def command(self, line):
        """Send one command line (unplug, replug, rc ST TH MODE, quit)."""
        self.proc.stdin.write(line + '\n')
        self.proc.stdin.flush()

    def pwm(self):
        """The last (steering_us, throttle_us) the board wrote to OCR1A/OCR1B."""
        with self._lock:
            for k, _, f in reversed(self.events):
                if k == 'PWM':
                    return int(f[0]), int(f[1])
        return None

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            try:
                self.command('quit')
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                os.killpg(self.proc.pid, 9)
                self.proc.wait(timeout=5)
        self._reader.join(timeout=2)
        return False
