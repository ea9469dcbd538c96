/* Protocol 3.0 wire layer (docs/protocol.md sections 3-7): constants, CRC-32C, COBS and
 * little-endian packing. Portable C11: no allocation, no OS, explicit widths, serialised byte
 * by byte (never by casting a buffer to a struct). */
#ifndef FW_PROTO_H
#define FW_PROTO_H

#include <stddef.h>
#include <stdint.h>

#define PROTO_MAJOR 3u
#define PROTO_MINOR 0u

#define PROTO_HEADER_LEN 3u      /* type u8, seq u16 */
#define PROTO_CRC_LEN 4u
#define PROTO_MAX_FRAME_LEN 64u  /* payload + CRC, any 2.x or 3.x frame */
#define PROTO_MAX_ENCODED_LEN 65u /* COBS of the largest frame, delimiter excluded */
#define PROTO_RX_BUFFER_LEN 72u  /* section 3.2: enough for the device */

#define PERIOD_US_MIN 500u
#define PERIOD_US_MAX 10000u
#define WATCHDOG_US_MAX 1000000u

enum msg_type {
    MSG_HELLO = 0x01, MSG_CONFIGURE = 0x02, MSG_ARM = 0x03, MSG_DISARM = 0x04,
    MSG_FORCE_COMMAND = 0x05, MSG_HEARTBEAT = 0x06, MSG_CLEAR_FAULT = 0x07,
    MSG_DEVICE_INFO = 0x81, MSG_ACK = 0x82, MSG_NACK = 0x83, MSG_STATE_REPORT = 0x84,
    MSG_DEVICE_HEARTBEAT = 0x86
};

/* Frame lengths (payload + CRC) of section 6; 0 for a reserved type. */
uint8_t proto_frame_len(uint8_t type);

enum device_state { ST_UNCONFIGURED = 0, ST_DISARMED = 1, ST_ARMED = 2, ST_STOPPING = 3 };

enum fault_bit {
    F_WATCHDOG = 1u << 0, F_END_STOP_NEG = 1u << 1, F_END_STOP_POS = 1u << 2,
    F_COMMAND_RANGE = 1u << 3, F_DRIVER = 1u << 4, F_ESTOP = 1u << 5, F_ENCODER = 1u << 6,
    F_INTERNAL = 1u << 7, F_POSITION_LIMIT = 1u << 8, F_CART_STUCK = 1u << 9,
    F_POLE_STUCK = 1u << 10, F_HOST_CLOSED = 1u << 11
};

enum switch_bit { SW_END_STOP_NEG = 1u << 0, SW_END_STOP_POS = 1u << 1, SW_ESTOP = 1u << 2 };

enum nack_code {
    NACK_UNKNOWN_TYPE = 0x01, NACK_BAD_LENGTH = 0x02, NACK_BAD_STATE = 0x03,
    NACK_INCOMPATIBLE_VERSION = 0x04, NACK_NOT_ARMED = 0x05, NACK_OUT_OF_RANGE = 0x06,
    NACK_BAD_CONFIG = 0x07, NACK_CONFIG_MISMATCH = 0x08, NACK_FAULT_LATCHED = 0x09,
    NACK_END_STOP_ACTIVE = 0x0A, NACK_FAULT_PERSISTS = 0x0B, NACK_WRONG_SESSION = 0x0C
};

/* CRC-32C (Castagnoli, reflected 0x82F63B78), section 3.3; table-driven. */
uint32_t crc32c(const uint8_t *p, size_t n);

/* COBS (section 3.1). encode: out must hold n + n / 254 + 1 bytes; returns its length.
 * decode: the reference decoder of section 3.4; returns the decoded length or -1. */
size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
int cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

static inline void put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}
static inline void put_u64(uint8_t *p, uint64_t v) {
    put_u32(p, (uint32_t)v); put_u32(p + 4, (uint32_t)(v >> 32));
}
static inline uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static inline uint64_t get_u64(const uint8_t *p) {
    return (uint64_t)get_u32(p) | ((uint64_t)get_u32(p + 4) << 32);
}
static inline int16_t get_i16(const uint8_t *p) { return (int16_t)get_u16(p); }
static inline int32_t get_i32(const uint8_t *p) { return (int32_t)get_u32(p); }

/* Frame a payload (header + body): append the CRC, COBS-encode, add the 0x00 delimiter.
 * out must hold PROTO_MAX_ENCODED_LEN + 1 bytes; returns the wire length. */
size_t proto_wire(const uint8_t *payload, size_t n, uint8_t *out);

#endif
