/* fw-vectors: the portable core driven line by line from stdin, for the protocol vectors
 * (docs/protocol-vectors.json, tests/test_protocol_vectors.py). A fake HAL prints what the
 * core does; nothing here is part of a firmware image.
 *
 *   in:  id DEVICE_ID POLE_CPR CART_CPR MAX_COMMAND | rx HEX | tick T POLE CART SW IN |
 *        clock T SW IN | close | shutdown | crc HEX | cobs HEX
 *   out: tx HEX (one device frame, delimiter included) | motor CMD | timer FIRST PERIOD |
 *        crc HEX8 | cobs HEX or cobs -1 | state STATE FAULTS RX_ERRORS FOREIGN APPLIED
 *        (at start-up and after every input line) */
#define _POSIX_C_SOURCE 200809L
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/device.h"
#include "../hal.h"

static fw_device_t dev;
static uint64_t now;

static void hex_out(const char *tag, const uint8_t *p, size_t n) {
    printf("%s ", tag);
    for (size_t i = 0; i < n; i++)
        printf("%02x", p[i]);
    printf("\n");
}

void hal_motor(int16_t command) { printf("motor %d\n", command); }
void hal_uart_write(const uint8_t *data, size_t n, int droppable) {
    (void)droppable;
    if (n == 1 && data[0] == 0)
        return; /* the delimiter before the first frame */
    hex_out("tx", data, n);
}
void hal_tick(uint64_t first, uint32_t period) { printf("timer %" PRIu64 " %u\n", first, period); }
uint64_t hal_now_us(void) { return now; }
void hal_status(uint8_t state, uint16_t faults, uint16_t rx_errors, uint8_t why) {
    (void)state; (void)faults; (void)rx_errors; (void)why;
}

static size_t unhex(const char *s, uint8_t *out, size_t cap) {
    size_t n = 0;
    while (s[0] && s[1] && n < cap) {
        unsigned v;
        if (sscanf(s, "%2x", &v) != 1)
            break;
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

int main(void) {
    char line[4096];
    static uint8_t buf[2048];
    fw_identity_t id = {0x5EED0001u, 0xF1A70002u, 4096, 2048, 26214};
    fw_init(&dev, &id);
    printf("state %u %u %u %u %d\n", dev.state, dev.faults, dev.rx_errors, dev.foreign_frames,
           dev.applied);
    fflush(stdout);
    while (fgets(line, sizeof line, stdin)) {
        line[strcspn(line, "\r\n")] = 0;
        char *arg = strchr(line, ' ');
        arg = arg ? arg + 1 : line + strlen(line);
        if (strncmp(line, "id ", 3) == 0) {
            unsigned long a, b, c, m;
            sscanf(arg, "%lu %lu %lu %lu", &a, &b, &c, &m);
            fw_identity_t i2 = {(uint32_t)a, 0xF1A70002u, (uint32_t)b, (uint32_t)c, (uint16_t)m};
            fw_init(&dev, &i2);
        } else if (strncmp(line, "rx ", 3) == 0) {
            fw_rx_bytes(&dev, buf, unhex(arg, buf, sizeof buf));
        } else if (strncmp(line, "tick ", 5) == 0) {
            long long t, pole, cart;
            unsigned sw, in;
            sscanf(arg, "%lld %lld %lld %u %u", &t, &pole, &cart, &sw, &in);
            now = (uint64_t)t;
            fw_sample(&dev, now, (int32_t)pole, (int32_t)cart, (uint8_t)sw, (uint8_t)in, true);
        } else if (strncmp(line, "clock ", 6) == 0) {
            long long t;
            unsigned sw, in;
            sscanf(arg, "%lld %u %u", &t, &sw, &in);
            now = (uint64_t)t;
            fw_sample(&dev, now, 0, 0, (uint8_t)sw, (uint8_t)in, false);
        } else if (strcmp(line, "close") == 0) {
            fw_port_closed(&dev);
        } else if (strcmp(line, "shutdown") == 0) {
            fw_shutdown(&dev);
        } else if (strncmp(line, "crc ", 4) == 0) {
            printf("crc %08x\n", crc32c(buf, unhex(arg, buf, sizeof buf)));
        } else if (strncmp(line, "cobs ", 5) == 0) {
            uint8_t out[256];
            int n = cobs_decode(buf, unhex(arg, buf, sizeof buf), out, sizeof out);
            if (n < 0)
                printf("cobs -1\n");
            else
                hex_out("cobs", out, (size_t)n);
        }
        printf("state %u %u %u %u %d\n", dev.state, dev.faults, dev.rx_errors,
               dev.foreign_frames, dev.applied);
        fflush(stdout);
    }
    return 0;
}
