/* The board's state machine in plain C (no Arduino headers): bytes and time in, the bytes to
 * send and the pulse widths to output out. docs/protocol.md, section 8, is its specification;
 * monet_ros/vehicle/virtual_arduino.py (FirmwareModel) is the same machine in Python, and
 * test/test_firmware_core.py runs the same scenarios against both.
 *
 * Time is a free-running millisecond counter (uint32_t, wrap-safe differences).
 */
#ifndef MONET_CORE_H
#define MONET_CORE_H

#include <stdint.h>

#include "monet_proto.h"

#ifdef __cplusplus
extern "C" {
#endif

/* STATUS counters, in STATUS order. */
enum monet_counter {
    MONET_C_FRAMES_OK = 0,
    MONET_C_ERR_COBS,
    MONET_C_ERR_LENGTH,
    MONET_C_ERR_CRC,
    MONET_C_ERR_TYPE,
    MONET_C_ERR_VALUE,
    MONET_C_ERR_SEQ,
    MONET_C_WATCHDOG_TRIPS,
    MONET_C_COUNT
};

typedef struct {
    uint16_t watchdog_ms;
    uint8_t arm_frames;
    uint16_t status_period_ms;
    uint16_t seq_window;
    uint8_t steering_reversed;
    uint8_t throttle_reversed;
    uint32_t board_id;
} monet_config_t;

/* One largest step: 0x00, HELLO and STATUS, each encoded with its delimiter. */
#define MONET_TX_MAX (1 + 2 * (MONET_MAX_ENCODED_LEN + 1))

typedef struct {
    monet_config_t cfg;
    uint8_t reset_cause;
    uint16_t session;       /* this board session's number, in HELLO; ARM must echo it */
    uint8_t mode;
    uint8_t arming;
    uint8_t arm_progress;
    uint8_t have_command;
    int16_t command_steering;
    int16_t command_throttle;
    uint32_t command_t;
    uint8_t have_valid;
    uint32_t last_valid_t;
    uint8_t seq_have;
    uint16_t seq_last;
    uint16_t last_host_seq;
    uint16_t counters[MONET_C_COUNT];
    uint16_t tx_seq;
    uint32_t reset_t;
    uint32_t next_status_t;
    uint8_t hello_pending;  /* send 0x00 + HELLO on the next step */
    uint8_t hellos_sent;
    uint16_t rc_steering_us;  /* as measured, 0 = no pulse */
    uint16_t rc_throttle_us;
    uint8_t rc_switch;
    uint16_t steering_us;   /* the outputs */
    uint16_t throttle_us;
    /* the non-blocking frame reader */
    uint8_t rx_buf[MONET_MAX_ENCODED_LEN];
    uint8_t rx_len;
    uint8_t rx_discarding;
    uint16_t rx_empty;
} monet_board_t;

/* The configuration calibration.h describes. */
void monet_default_config(monet_config_t *cfg);
/* Reset: neutral, DISARMED, counters 0; HELLO (with ``session``) on the next step. */
void monet_board_init(monet_board_t *b, const monet_config_t *cfg, uint8_t reset_cause,
                      uint16_t session, uint32_t now);
/* One byte from the host's serial line. */
void monet_board_rx(monet_board_t *b, uint8_t byte, uint32_t now);
/* What the RC receiver reads (0 = no pulse); the mode channel's pulse picks manual. */
void monet_board_set_rc(monet_board_t *b, uint16_t steering_us, uint16_t throttle_us,
                        uint16_t mode_us);
/* Advance to ``now``: watchdog, RC override, outputs; writes the bytes to send into ``out``
 * (MONET_TX_MAX bytes) and returns their number. */
uint8_t monet_board_step(monet_board_t *b, uint32_t now, uint8_t *out);

#ifdef __cplusplus
}
#endif

#endif
