/* The board's state machine; specification: docs/protocol.md, section 8. */
#include "monet_core.h"

#include "calibration.h"

void monet_default_config(monet_config_t *cfg)
{
    cfg->watchdog_ms = MONET_WATCHDOG_MS;
    cfg->arm_frames = MONET_ARM_FRAMES;
    cfg->status_period_ms = MONET_STATUS_PERIOD_MS;
    cfg->seq_window = MONET_SEQ_WINDOW;
    cfg->steering_reversed = MONET_STEERING_REVERSED;
    cfg->throttle_reversed = MONET_THROTTLE_REVERSED;
    cfg->board_id = MONET_DEFAULT_BOARD_ID;
}

void monet_board_init(monet_board_t *b, const monet_config_t *cfg, uint8_t reset_cause,
                      uint16_t session, uint32_t now)
{
    uint16_t rc_st = b->rc_steering_us, rc_th = b->rc_throttle_us;
    uint8_t rc_sw = b->rc_switch;
    uint8_t *p = (uint8_t *)b;
    for (uint16_t i = 0; i < sizeof(*b); i++)
        p[i] = 0;
    b->cfg = *cfg;
    /* The receiver is outside the board: what it sends survives a reset. */
    b->rc_steering_us = rc_st;
    b->rc_throttle_us = rc_th;
    b->rc_switch = rc_sw;
    b->reset_cause = reset_cause;
    b->session = session;
    b->mode = MONET_DISARMED;
    b->reset_t = now;
    b->hello_pending = 1;
    b->next_status_t = now; /* STATUS right after HELLO, then every status_period_ms */
    b->steering_us = MONET_NEUTRAL_US;
    b->throttle_us = MONET_NEUTRAL_US;
}

void monet_board_set_rc(monet_board_t *b, uint16_t steering_us, uint16_t throttle_us,
                        uint16_t mode_us)
{
    b->rc_steering_us = steering_us;
    b->rc_throttle_us = throttle_us;
    b->rc_switch = mode_us >= MONET_RC_VALID_MIN_US && mode_us <= MONET_RC_VALID_MAX_US
                   && mode_us > MONET_RC_SWITCH_ON_US;
}

static uint8_t rc_valid(uint16_t us)
{
    return us >= MONET_RC_VALID_MIN_US && us <= MONET_RC_VALID_MAX_US;
}

static uint16_t rc_to_servo(uint16_t us)
{
    if (!rc_valid(us))
        return MONET_NEUTRAL_US;
    if (us < MONET_SERVO_MIN_US)
        return MONET_SERVO_MIN_US;
    if (us > MONET_SERVO_MAX_US)
        return MONET_SERVO_MAX_US;
    return us;
}

static void break_arming(monet_board_t *b)
{
    b->arming = 0;
    b->arm_progress = 0;
}

static void reject(monet_board_t *b, uint8_t counter)
{
    b->counters[counter]++;
    /* "N consecutive valid frames": any rejected frame restarts arming. */
    break_arming(b);
}

static uint8_t seq_accept(monet_board_t *b, uint16_t seq)
{
    if (b->seq_have) {
        uint16_t d = (uint16_t)(seq - b->seq_last);
        /* d == 0 repeat, d >= 32768 stale, d > window jump. */
        if (d == 0 || d >= 0x8000u || d > b->cfg.seq_window)
            return 0;
    }
    b->seq_have = 1;
    b->seq_last = seq;
    return 1;
}

static void count_towards_arming(monet_board_t *b)
{
    if (!b->arming)
        return;
    b->arm_progress++;
    if (b->arm_progress >= b->cfg.arm_frames) {
        b->mode = MONET_ARMED;
        break_arming(b);
        /* Only commands received while armed may move the car. */
        b->have_command = 0;
    }
}

static void on_frame(monet_board_t *b, uint8_t type, uint16_t seq, const uint32_t *f,
                     uint32_t now)
{
    if (type == MONET_ARM && monet_payload_len(MONET_ARM) == 2 && f[0] != b->session) {
        /* An ARM from another board session (a recording, a host that missed HELLO). */
        reject(b, MONET_C_ERR_VALUE);
        return;
    }
    if (!seq_accept(b, seq)) {
        reject(b, MONET_C_ERR_SEQ);
        return;
    }
    b->counters[MONET_C_FRAMES_OK]++;
    b->have_valid = 1;
    b->last_valid_t = now;
    b->last_host_seq = seq;
    if (b->mode == MONET_RC_OVERRIDE)
        return; /* the human has the car: the host is heard (watchdog fed) but not obeyed */
    if (type == MONET_DISARM) {
        b->mode = MONET_DISARMED;
        break_arming(b);
        b->have_command = 0;
        return;
    }
    if (type == MONET_ARM && b->mode != MONET_ARMED && !b->arming) {
        b->arming = 1;
        b->arm_progress = 0;
        return;
    }
    if (type == MONET_COMMAND) {
        b->have_command = 1;
        b->command_steering = (int16_t)(uint16_t)f[0];
        b->command_throttle = (int16_t)(uint16_t)f[1];
        b->command_t = now;
    }
    count_towards_arming(b);
}

static void end_frame(monet_board_t *b, uint32_t now)
{
    uint8_t type;
    uint16_t seq;
    uint32_t fields[MONET_MAX_FIELDS];
    uint8_t err = monet_decode(b->rx_buf, b->rx_len, MONET_ACCEPT_HOST_TO_BOARD, &type, &seq,
                               fields);
    b->rx_len = 0;
    if (err != MONET_OK) {
        reject(b, (uint8_t)(MONET_C_ERR_COBS + err - MONET_ERR_COBS));
        return;
    }
    on_frame(b, type, seq, fields, now);
}

void monet_board_rx(monet_board_t *b, uint8_t byte, uint32_t now)
{
    if (byte == 0) {
        if (b->rx_discarding) {
            b->rx_discarding = 0;
        } else if (b->rx_len == 0) {
            b->rx_empty++; /* an empty frame is a resync, not an error */
        } else {
            end_frame(b, now);
        }
        return;
    }
    if (b->rx_discarding)
        return;
    if (b->rx_len >= MONET_MAX_ENCODED_LEN) {
        /* Too long for any frame: count it once, skip to the next delimiter. */
        b->rx_discarding = 1;
        b->rx_len = 0;
        reject(b, MONET_C_ERR_LENGTH);
        return;
    }
    b->rx_buf[b->rx_len++] = byte;
}

static uint8_t emit(monet_board_t *b, uint8_t type, const uint32_t *fields, uint8_t *out)
{
    uint8_t n = monet_encode(type, b->tx_seq, fields, out);
    b->tx_seq++;
    return n;
}

static uint8_t emit_hello(monet_board_t *b, uint8_t *out)
{
    uint32_t f[10];
    f[0] = MONET_PROTOCOL_VERSION;
    f[1] = MONET_FW_MAJOR;
    f[2] = MONET_FW_MINOR;
    f[3] = MONET_FW_PATCH;
    f[4] = b->cfg.board_id;
    f[5] = b->reset_cause;
    f[6] = b->cfg.watchdog_ms;
    f[7] = b->cfg.arm_frames;
    f[8] = (b->cfg.steering_reversed ? MONET_FLAG_STEERING_REVERSED : 0)
           | (b->cfg.throttle_reversed ? MONET_FLAG_THROTTLE_REVERSED : 0);
    f[9] = b->session;
    b->hellos_sent++;
    return emit(b, MONET_HELLO, f, out);
}

static uint8_t emit_status(monet_board_t *b, uint32_t now, uint8_t *out)
{
    uint32_t f[16];
    f[0] = b->mode;
    f[1] = b->mode == MONET_ARMED ? b->cfg.arm_frames : (b->arming ? b->arm_progress : 0);
    f[2] = b->steering_us;
    f[3] = b->throttle_us;
    f[4] = b->rc_steering_us;
    f[5] = b->rc_throttle_us;
    f[6] = b->last_host_seq;
    for (uint8_t i = 0; i < MONET_C_COUNT; i++)
        f[7 + i] = b->counters[i];
    f[15] = now - b->reset_t;
    return emit(b, MONET_STATUS, f, out);
}

static void update_outputs(monet_board_t *b, uint32_t now)
{
    if (b->mode == MONET_RC_OVERRIDE) {
        b->steering_us = rc_to_servo(b->rc_steering_us);
        b->throttle_us = rc_to_servo(b->rc_throttle_us);
    } else if (b->mode == MONET_ARMED && b->have_command
               && (uint32_t)(now - b->command_t) < b->cfg.watchdog_ms) {
        b->steering_us = monet_command_to_us(b->command_steering, b->cfg.steering_reversed);
        b->throttle_us = monet_command_to_us(b->command_throttle, b->cfg.throttle_reversed);
    } else {
        b->steering_us = MONET_NEUTRAL_US;
        b->throttle_us = MONET_NEUTRAL_US;
    }
}

uint8_t monet_board_step(monet_board_t *b, uint32_t now, uint8_t *out)
{
    uint8_t n = 0;
    uint8_t rc_active = b->rc_switch && rc_valid(b->rc_steering_us)
                        && rc_valid(b->rc_throttle_us);
    if (rc_active) {
        if (b->mode != MONET_RC_OVERRIDE) {
            b->mode = MONET_RC_OVERRIDE;
            break_arming(b);
            b->have_command = 0;
        }
    } else if (b->mode == MONET_RC_OVERRIDE) {
        /* Handing back from the human never resumes autonomy by itself. */
        b->mode = MONET_DISARMED;
    }
    if (b->have_valid && (uint32_t)(now - b->last_valid_t) >= b->cfg.watchdog_ms) {
        if (b->mode == MONET_ARMED) {
            b->mode = MONET_FAILSAFE;
            b->counters[MONET_C_WATCHDOG_TRIPS]++;
        }
        break_arming(b);
        /* The gap ends the host's session: a new board session, announced by a new HELLO, so
         * that frames recorded before it (an ARM with the old number) cannot arm the board. */
        b->seq_have = 0;
        b->have_valid = 0;
        b->session++;
        b->hello_pending = 1;
    }
    update_outputs(b, now);
    if (b->hello_pending) {
        b->hello_pending = 0;
        /* A leading delimiter ends any partial frame left in the host's decoder. */
        out[n++] = 0;
        n += emit_hello(b, out + n);
    }
    if ((int32_t)(now - b->next_status_t) >= 0) {
        n += emit_status(b, now, out + n);
        b->next_status_t += b->cfg.status_period_ms;
        if ((int32_t)(now - b->next_status_t) >= 0)
            b->next_status_t = now + b->cfg.status_period_ms;
    }
    return n;
}
