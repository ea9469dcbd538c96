/* Protocol 3.0 wire layer: CRC-32C, COBS, frame lengths (docs/protocol.md sections 3 and 6). */
#include "proto.h"

#include <string.h>

uint8_t proto_frame_len(uint8_t type) {
    switch (type) {
    case MSG_HELLO: return 13;
    case MSG_CONFIGURE: return 49;
    case MSG_ARM: case MSG_DISARM: case MSG_HEARTBEAT: return 11;
    case MSG_FORCE_COMMAND: case MSG_CLEAR_FAULT: return 13;
    case MSG_DEVICE_INFO: return 34;
    case MSG_ACK: return 10;
    case MSG_NACK: return 15;
    case MSG_STATE_REPORT: return 35;
    case MSG_DEVICE_HEARTBEAT: return 21;
    default: return 0;
    }
}

/* 256-entry table of the reflected polynomial, built once (1 KiB of RAM; a board with a CRC
 * peripheral with programmable polynomial may use it instead). */
static uint32_t crc_table[256];
static int crc_ready;

static void crc_init(void) {
    for (uint32_t i = 0; i < 256u; i++) {
        uint32_t c = i;
        for (int k = 0; k < 8; k++)
            c = (c >> 1) ^ (0x82F63B78u & (0u - (c & 1u)));
        crc_table[i] = c;
    }
    crc_ready = 1;
}

uint32_t crc32c(const uint8_t *p, size_t n) {
    if (!crc_ready)
        crc_init();
    uint32_t crc = 0xFFFFFFFFu;
    while (n--)
        crc = (crc >> 8) ^ crc_table[(crc ^ *p++) & 0xFFu];
    return crc ^ 0xFFFFFFFFu;
}

size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out) {
    size_t code_at = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
            continue;
        }
        out[o++] = in[i];
        if (++code == 0xFF) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        }
    }
    out[code_at] = code;
    return o;
}

int cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap) {
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i++];
        if (code == 0)
            return -1;
        for (uint8_t k = 1; k < code; k++) {
            if (i >= n || in[i] == 0 || o >= cap)
                return -1;
            out[o++] = in[i++];
        }
        if (code != 0xFF && i < n) { /* implicit zero between two blocks */
            if (o >= cap)
                return -1;
            out[o++] = 0;
        }
    }
    return (int)o;
}

size_t proto_wire(const uint8_t *payload, size_t n, uint8_t *out) {
    uint8_t frame[PROTO_MAX_FRAME_LEN];
    if (n + PROTO_CRC_LEN > sizeof frame)
        return 0;
    memcpy(frame, payload, n);
    put_u32(frame + n, crc32c(payload, n));
    size_t len = cobs_encode(frame, n + PROTO_CRC_LEN, out);
    out[len++] = 0;
    return len;
}
