/* The wire protocol in plain C; specification: docs/protocol.md. */
#include "monet_proto.h"
#include "calibration.h"

/* MONET_SESSION_ECHO 1: HELLO carries the board's session number and ARM must echo it
 * (docs/protocol.md, section 6). */
#ifndef MONET_SESSION_ECHO
#define MONET_SESSION_ECHO 1
#endif

uint16_t monet_crc16(const uint8_t *data, size_t len)
{
    uint16_t crc = 0xFFFF;
    while (len--) {
        crc ^= (uint16_t)(*data++) << 8;
        for (uint8_t i = 0; i < 8; i++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

size_t monet_cobs_encode(const uint8_t *in, size_t len, uint8_t *out)
{
    size_t code_at = 0;
    size_t n = 1;
    uint8_t code = 1;
    int open = 1;
    for (size_t i = 0; i < len; i++) {
        uint8_t byte = in[i];
        if (byte) {
            out[n++] = byte;
            code++;
        }
        if (!byte || code == 0xFF) {
            out[code_at] = code;
            code = 1;
            /* A full block that ends the input gets no empty block after it (canonical). */
            if (!byte || i + 1 < len) {
                code_at = n++;
                open = 1;
            } else {
                open = 0;
            }
        }
    }
    if (open)
        out[code_at] = code;
    return n;
}

int monet_cobs_decode(const uint8_t *in, size_t len, uint8_t *out)
{
    size_t i = 0;
    int n = 0;
    if (len == 0)
        return -1;
    while (i < len) {
        uint8_t code = in[i];
        if (code == 0)
            return -1;
        size_t end = i + code;
        if (end > len)
            return -1;
        for (size_t j = i + 1; j < end; j++) {
            if (in[j] == 0)
                return -1;
            out[n++] = in[j];
        }
        i = end;
        if (code != 0xFF && i < len)
            out[n++] = 0;
    }
    return n;
}

const char *monet_layout(uint8_t type)
{
    switch (type) {
    case MONET_COMMAND:
        return "hh";
    case MONET_ARM:
        return MONET_SESSION_ECHO ? "H" : "";
    case MONET_DISARM:
    case MONET_HEARTBEAT:
        return "";
    case MONET_HELLO:
        return MONET_SESSION_ECHO ? "BBBBIBHBBH" : "BBBBIBHBB";
    case MONET_STATUS:
        return "BBHHHHHHHHHHHHHI";
    default:
        return 0;
    }
}

static uint8_t code_size(char code)
{
    return code == 'B' ? 1 : (code == 'I' ? 4 : 2);
}

uint8_t monet_payload_len(uint8_t type)
{
    const char *layout = monet_layout(type);
    uint8_t n = 0;
    if (!layout)
        return 0;
    while (*layout)
        n += code_size(*layout++);
    return n;
}

static int16_t as_i16(uint32_t v)
{
    return (int16_t)(uint16_t)v;
}

uint8_t monet_fields_valid(uint8_t type, const uint32_t *f)
{
    switch (type) {
    case MONET_COMMAND:
        for (uint8_t i = 0; i < 2; i++) {
            int16_t v = as_i16(f[i]);
            if (v < -MONET_COMMAND_SCALE || v > MONET_COMMAND_SCALE)
                return 0;
        }
        return 1;
    case MONET_HELLO:
        /* reset_cause, flags, watchdog_ms and arm_frames (section 5). */
        return f[5] <= MONET_RESET_SOFTWARE
               && !(f[8] & ~(uint32_t)(MONET_FLAG_STEERING_REVERSED
                                       | MONET_FLAG_THROTTLE_REVERSED))
               && f[6] >= 1 && f[7] >= 1;
    case MONET_STATUS:
        return f[0] <= MONET_FAILSAFE;
    default:
        return 1;
    }
}

static uint8_t pack(const char *layout, const uint32_t *fields, uint8_t *out)
{
    uint8_t n = 0;
    for (; *layout; layout++, fields++) {
        uint32_t v = *fields;
        uint8_t size = code_size(*layout);
        for (uint8_t k = 0; k < size; k++) {
            out[n++] = (uint8_t)v;
            v >>= 8;
        }
    }
    return n;
}

static void unpack(const char *layout, const uint8_t *in, uint32_t *fields)
{
    for (; *layout; layout++, fields++) {
        uint8_t size = code_size(*layout);
        uint32_t v = 0;
        for (uint8_t k = size; k > 0; k--)
            v = (v << 8) | in[k - 1];
        if (*layout == 'h')
            v = (uint32_t)(int32_t)(int16_t)(uint16_t)v;
        *fields = v;
        in += size;
    }
}

static uint8_t fits(const char *layout, const uint32_t *fields)
{
    for (; *layout; layout++, fields++) {
        uint32_t v = *fields;
        if (*layout == 'B' && v > 0xFF)
            return 0;
        if (*layout == 'H' && v > 0xFFFF)
            return 0;
        if (*layout == 'h' && (int32_t)v != (int32_t)(int16_t)(uint16_t)v)
            return 0;
    }
    return 1;
}

uint8_t monet_encode(uint8_t type, uint16_t seq, const uint32_t *fields, uint8_t *out)
{
    uint8_t body[MONET_MAX_FRAME_LEN];
    const char *layout = monet_layout(type);
    if (!layout || !fits(layout, fields) || !monet_fields_valid(type, fields))
        return 0;
    body[0] = type;
    body[1] = (uint8_t)seq;
    body[2] = (uint8_t)(seq >> 8);
    uint8_t n = MONET_HEADER_LEN + pack(layout, fields, body + MONET_HEADER_LEN);
    uint16_t crc = monet_crc16(body, n);
    body[n++] = (uint8_t)crc;
    body[n++] = (uint8_t)(crc >> 8);
    uint8_t len = (uint8_t)monet_cobs_encode(body, n, out);
    out[len++] = 0;
    return len;
}

uint8_t monet_decode(const uint8_t *enc, uint8_t len, uint8_t accept, uint8_t *type,
                     uint16_t *seq, uint32_t *fields)
{
    uint8_t body[MONET_MAX_ENCODED_LEN];
    if (len > MONET_MAX_ENCODED_LEN)
        return MONET_ERR_LENGTH;
    int n = monet_cobs_decode(enc, len, body);
    if (n < 0)
        return MONET_ERR_COBS;
    if (n < MONET_MIN_FRAME_LEN || n > MONET_MAX_FRAME_LEN)
        return MONET_ERR_LENGTH;
    uint16_t crc = (uint16_t)(body[n - 2] | ((uint16_t)body[n - 1] << 8));
    if (crc != monet_crc16(body, (size_t)n - MONET_CRC_LEN))
        return MONET_ERR_CRC;
    const char *layout = monet_layout(body[0]);
    uint8_t direction = (body[0] & 0x80) ? MONET_ACCEPT_BOARD_TO_HOST : MONET_ACCEPT_HOST_TO_BOARD;
    if (!layout || !(accept & direction))
        return MONET_ERR_TYPE;
    if (n - MONET_HEADER_LEN - MONET_CRC_LEN != monet_payload_len(body[0]))
        return MONET_ERR_LENGTH;
    unpack(layout, body + MONET_HEADER_LEN, fields);
    if (!monet_fields_valid(body[0], fields))
        return MONET_ERR_VALUE;
    *type = body[0];
    *seq = (uint16_t)(body[1] | ((uint16_t)body[2] << 8));
    return MONET_OK;
}

uint16_t monet_command_to_us(int16_t value, uint8_t reversed)
{
    int32_t v = reversed ? -(int32_t)value : value;
    /* 1500 + v * 500 / 1000 with C division (truncation toward zero). */
    return (uint16_t)(MONET_NEUTRAL_US + v * MONET_HALF_RANGE_US / MONET_COMMAND_SCALE);
}
