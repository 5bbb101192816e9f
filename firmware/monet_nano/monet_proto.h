/* The host <-> board wire protocol in plain C (no Arduino headers): CRC-16/CCITT-FALSE, COBS,
 * frame encoding and the stateless checks of docs/protocol.md, section 3. Builds for the
 * ATmega328P (avr-gcc) and for the host (cc), where test/test_firmware_core.py holds it to
 * test/data/golden_frames.json.
 */
#ifndef MONET_PROTO_H
#define MONET_PROTO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define MONET_PROTOCOL_VERSION 1
#define MONET_HEADER_LEN 3
#define MONET_CRC_LEN 2
#define MONET_MIN_FRAME_LEN 5
#define MONET_MAX_FRAME_LEN 64
/* COBS adds one byte per started 254-byte block: 64 -> 65 (docs/protocol.md, section 2). */
#define MONET_MAX_ENCODED_LEN (MONET_MAX_FRAME_LEN + MONET_MAX_FRAME_LEN / 254 + 1)
#define MONET_COMMAND_SCALE 1000

enum monet_type {
    MONET_COMMAND = 0x01,
    MONET_ARM = 0x02,
    MONET_DISARM = 0x03,
    MONET_HEARTBEAT = 0x04,
    MONET_HELLO = 0x81,
    MONET_STATUS = 0x82
};

/* Which directions a decoder accepts (the high bit of the type is the direction). */
#define MONET_ACCEPT_HOST_TO_BOARD 0x01
#define MONET_ACCEPT_BOARD_TO_HOST 0x02

/* Decoder verdicts, in the order the checks run; 0 is an accepted frame. */
enum monet_error {
    MONET_OK = 0,
    MONET_ERR_COBS = 1,
    MONET_ERR_LENGTH = 2,
    MONET_ERR_CRC = 3,
    MONET_ERR_TYPE = 4,
    MONET_ERR_VALUE = 5
};

enum monet_mode { MONET_DISARMED = 0, MONET_ARMED = 1, MONET_RC_OVERRIDE = 2, MONET_FAILSAFE = 3 };

enum monet_reset_cause {
    MONET_RESET_UNKNOWN = 0,
    MONET_RESET_POWER_ON = 1,
    MONET_RESET_EXTERNAL = 2,
    MONET_RESET_BROWN_OUT = 3,
    MONET_RESET_WATCHDOG = 4,
    MONET_RESET_SOFTWARE = 5
};

#define MONET_FLAG_STEERING_REVERSED 0x01
#define MONET_FLAG_THROTTLE_REVERSED 0x02

/* Field counts per type; a message travels as an array of uint32_t fields in wire order
 * (signed fields as their two's complement). */
#define MONET_MAX_FIELDS 16

uint16_t monet_crc16(const uint8_t *data, size_t len);
/* COBS: returns the encoded length (no delimiter); out needs len + len / 254 + 1 bytes. */
size_t monet_cobs_encode(const uint8_t *in, size_t len, uint8_t *out);
/* Returns the decoded length, or -1 for malformed input (empty, a zero byte, a short block). */
int monet_cobs_decode(const uint8_t *in, size_t len, uint8_t *out);

/* The payload layout of a type ("h" i16, "H" u16, "B" u8, "I" u32), NULL if unknown. */
const char *monet_layout(uint8_t type);
uint8_t monet_payload_len(uint8_t type);

/* Encode type, seq and fields as COBS(body) + 0x00 into out (MONET_MAX_ENCODED_LEN + 1
 * bytes); returns the bytes written, 0 for an unknown type or an invalid value. */
uint8_t monet_encode(uint8_t type, uint16_t seq, const uint32_t *fields, uint8_t *out);

/* Check one encoded frame (no delimiter) and unpack it; returns a monet_error. */
uint8_t monet_decode(const uint8_t *enc, uint8_t len, uint8_t accept, uint8_t *type,
                     uint16_t *seq, uint32_t *fields);

/* The value checks of section 5 for a type's fields; 1 if valid. */
uint8_t monet_fields_valid(uint8_t type, const uint32_t *fields);

/* The pulse width for a command value in [-1000, 1000] (C integer division). */
uint16_t monet_command_to_us(int16_t value, uint8_t reversed);

#ifdef __cplusplus
}
#endif

#endif
