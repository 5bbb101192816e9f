/* Host-only glue for the tests (test/test_firmware_core.py): the C core behind a flat API that
 * ctypes can call, plus the exhaustive bit-flip check, which is too slow to drive from Python.
 * Not part of the firmware. */
#include <stdlib.h>
#include <string.h>

#include "../monet_nano/monet_core.h"

monet_board_t *mh_new(void)
{
    return calloc(1, sizeof(monet_board_t));
}

void mh_free(monet_board_t *b)
{
    free(b);
}

void mh_init(monet_board_t *b, uint8_t cause, uint16_t session, uint32_t now,
             uint16_t watchdog_ms, uint8_t arm_frames, uint16_t status_period_ms,
             uint8_t steering_reversed, uint8_t throttle_reversed, uint32_t board_id)
{
    monet_config_t cfg;
    monet_default_config(&cfg);
    cfg.watchdog_ms = watchdog_ms;
    cfg.arm_frames = arm_frames;
    cfg.status_period_ms = status_period_ms;
    cfg.steering_reversed = steering_reversed;
    cfg.throttle_reversed = throttle_reversed;
    cfg.board_id = board_id;
    monet_board_init(b, &cfg, cause, session, now);
}

void mh_rx(monet_board_t *b, const uint8_t *data, uint32_t n, uint32_t now)
{
    for (uint32_t i = 0; i < n; i++)
        monet_board_rx(b, data[i], now);
}

void mh_set_rc(monet_board_t *b, uint16_t st, uint16_t th, uint16_t mode_us)
{
    monet_board_set_rc(b, st, th, mode_us);
}

uint32_t mh_step(monet_board_t *b, uint32_t now, uint8_t *out)
{
    return monet_board_step(b, now, out);
}

/* mode, arming, arm_progress, steering_us, throttle_us, session, hellos_sent, rx_len,
 * then the 8 counters. */
void mh_state(const monet_board_t *b, uint32_t *s)
{
    s[0] = b->mode;
    s[1] = b->arming;
    s[2] = b->arm_progress;
    s[3] = b->steering_us;
    s[4] = b->throttle_us;
    s[5] = b->session;
    s[6] = b->hellos_sent;
    s[7] = b->rx_len;
    for (int i = 0; i < MONET_C_COUNT; i++)
        s[8 + i] = b->counters[i];
}

uint32_t mh_sizeof_board(void)
{
    return sizeof(monet_board_t);
}

/* Split a byte stream at 0x00 as a receiver does and count the frames that decode. */
static uint32_t accepted_frames(const uint8_t *data, uint32_t n)
{
    uint32_t ok = 0, start = 0;
    uint8_t type;
    uint16_t seq;
    uint32_t fields[MONET_MAX_FIELDS];
    for (uint32_t i = 0; i <= n; i++) {
        if (i < n && data[i] != 0)
            continue;
        uint32_t len = i - start;
        if (len > 0 && len <= 255
            && monet_decode(data + start, (uint8_t)len,
                            MONET_ACCEPT_HOST_TO_BOARD | MONET_ACCEPT_BOARD_TO_HOST, &type, &seq,
                            fields) == MONET_OK)
            ok++;
        start = i + 1;
    }
    return ok;
}

/* Every single- and every double-bit flip of ``frame`` (with its delimiter; a 0x00 is appended
 * so a flipped delimiter still ends the frame): counts[0..1] flips tried, counts[2..3] flips
 * that let a frame through. */
void mh_flips(const uint8_t *frame, uint32_t n, uint32_t *counts)
{
    uint8_t buf[300];
    uint32_t bits = n * 8;
    memset(counts, 0, 4 * sizeof *counts);
    if (n + 1 > sizeof buf)
        return;
    for (uint32_t a = 0; a < bits; a++) {
        memcpy(buf, frame, n);
        buf[n] = 0;
        buf[a / 8] ^= (uint8_t)(1u << (a % 8));
        counts[0]++;
        counts[2] += accepted_frames(buf, n + 1) != 0;
        for (uint32_t c = a + 1; c < bits; c++) {
            buf[c / 8] ^= (uint8_t)(1u << (c % 8));
            counts[1]++;
            counts[3] += accepted_frames(buf, n + 1) != 0;
            buf[c / 8] ^= (uint8_t)(1u << (c % 8));
        }
    }
}
