"""`make firmware` builds the Nano sketch from Debian's packages; flash and RAM stay under 90%."""
import re

import firmware_harness as fh
import pytest

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

# The Nano's ATmega328P with its 2 KiB bootloader (arduino-core-avr boards.txt, nano).
FLASH_BYTES = 30720
RAM_BYTES = 2048


def test_make_firmware_builds_elf_and_hex_within_budget(tmp_path):
    """An .elf and a .hex; program and data sizes reported and each at most 90% of the chip."""
    fh.require_tools()
    elf, hexfile, size = fh.build_firmware(tmp_path / 'obj')
    assert elf.stat().st_size > 0 and hexfile.read_text().startswith(':')
    flash = int(re.search(r'Program:\s+(\d+) bytes', size).group(1))
    ram = int(re.search(r'Data:\s+(\d+) bytes', size).group(1))
    print(f'\nfirmware: flash {flash} B of {FLASH_BYTES} ({100 * flash / FLASH_BYTES:.1f}%), '
          f'RAM (static) {ram} B of {RAM_BYTES} ({100 * ram / RAM_BYTES:.1f}%)')
    assert flash <= 0.9 * FLASH_BYTES
    assert ram <= 0.9 * RAM_BYTES
    # PWM from Timer1 registers, RC by pin-change interrupts: no Servo library, no pulseIn.
    sketch = (fh.FIRMWARE / 'monet_nano' / 'monet_nano.ino').read_text()
    assert 'Servo.h' not in sketch and 'pulseIn(' not in sketch
    for src in ('monet_proto.c', 'monet_core.c', 'monet_proto.h', 'monet_core.h'):
        includes = re.findall(r'#include\s+\S+', (fh.FIRMWARE / 'monet_nano' / src).read_text())
        assert set(includes) <= {'#include <stddef.h>', '#include <stdint.h>',
                                 '#include "monet_proto.h"', '#include "monet_core.h"',
                                 '#include "calibration.h"'}, (src, includes)
