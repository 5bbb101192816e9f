/* Calibration and configuration of the Nano firmware: the one place to edit for a new car.
 *
 * Pulse widths are microseconds. The protocol (docs/protocol.md, sections 5 and 8) maps a
 * command v in [-1000, 1000] to NEUTRAL + v * HALF_RANGE / 1000 and limits nothing; the end
 * points below are what a full command produces. See README.md, "Calibrating neutral and end
 * points", for how to measure them on the car.
 */
#ifndef MONET_CALIBRATION_H
#define MONET_CALIBRATION_H

/* Firmware version, reported in HELLO. */
#define MONET_FW_MAJOR 0
#define MONET_FW_MINOR 2
#define MONET_FW_PATCH 0

/* Output pulses (both channels): neutral and the swing of a full command either way. The
 * protocol fixes 1500 +/- 500 us; a servo whose mechanical centre is off is trimmed with its
 * horn or linkage, not here, so that host and board agree on what a command means. */
#define MONET_NEUTRAL_US 1500
#define MONET_HALF_RANGE_US 500
#define MONET_SERVO_MIN_US 1000
#define MONET_SERVO_MAX_US 2000

/* Channel reversal (reported in HELLO flags): 1 if a + command must give a shorter pulse. */
#define MONET_STEERING_REVERSED 0
#define MONET_THROTTLE_REVERSED 0

/* RC receiver: a pulse outside this band is no signal; the mode channel above
 * MONET_RC_SWITCH_ON_US (with valid steering and throttle) hands the car to the human. */
#define MONET_RC_VALID_MIN_US 900
#define MONET_RC_VALID_MAX_US 2100
#define MONET_RC_SWITCH_ON_US 1700
/* No edge on a receiver channel for this long: that channel reads 0 (no signal). */
#define MONET_RC_TIMEOUT_MS 100

/* Link watchdog, arming and STATUS period (docs/protocol.md, section 9). */
#define MONET_WATCHDOG_MS 250
#define MONET_ARM_FRAMES 5
#define MONET_STATUS_PERIOD_MS 50
#define MONET_SEQ_WINDOW 1024

/* Board id used while EEPROM bytes 0-3 are erased (0xFFFFFFFF): 'MONE'. */
#define MONET_DEFAULT_BOARD_ID 0x4D4F4E45UL

#endif
