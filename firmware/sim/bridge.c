/* hal.h for the simulated board: records to and from the physics bridge (see bridge.h). */
#include "bridge.h"

#include "../core/device.h"
#include "../hal.h"

static fw_device_t device;
static bool identified, shutdown_requested, lockstep;
static uint32_t now_high; /* the clock's upper 32 bits: the 'S' record carries the lower */
static uint32_t now_low;
static int16_t motor_sent;
static bool status_sent;
static uint8_t sent_state;
static uint16_t sent_faults, sent_rx_errors;
static uint64_t now_us;
static uint8_t last_state;
static uint8_t rec[32];
static int32_t last_pole, last_cart; /* the counts of the last sample record ('S' or 'd') */
static uint8_t rec_len;

static uint8_t record_len(uint8_t kind) {
    switch (kind) {
    case 'I': return 16;
    case 'S': return 14;
    case 'd': return 6;
    case 'C': case 'X': return 1;
    default: return 0;
    }
}

static void sample(uint32_t low, int32_t pole, int32_t cart, uint8_t bits) {
    /* extend the 32-bit time to 64 bits, as firmware extends a hardware counter */
    if (low < now_low)
        now_high++;
    now_low = low;
    now_us = ((uint64_t)now_high << 32) | low;
    last_pole = pole;
    last_cart = cart;
    /* bits: switches 0-2, inputs 3-5, tick 7 */
    fw_sample(&device, now_us, pole, cart, bits & 7u, (bits >> 3) & 7u, (bits & 0x80u) != 0);
}

static void dispatch(void) {
    const uint8_t *r = rec;
    switch (r[0]) {
    case 'I': {
        fw_identity_t id = {get_u32(r + 1), 0xF1A70002u, get_u32(r + 5), get_u32(r + 9),
                            get_u16(r + 13)};
        lockstep = r[15] != 0;
        motor_sent = 1; /* fw_init's motor off goes out */
        fw_init(&device, &id);
        identified = true;
        break;
    }
    case 'S':
        if (identified)
            sample(get_u32(r + 1), get_i32(r + 5), get_i32(r + 9), r[13]);
        break;
    case 'd': /* the compact sample: steps from the last one */
        if (identified)
            sample(now_low + get_u16(r + 3), last_pole + (int8_t)r[1], last_cart + (int8_t)r[2],
                   r[5]);
        break;
    case 'C':
        if (identified)
            fw_port_closed(&device);
        break;
    case 'X':
        shutdown_requested = true;
        if (identified)
            fw_shutdown(&device);
        break;
    default:
        break;
    }
}

bool sim_bridge_feed(const uint8_t *data, size_t n) {
    for (size_t i = 0; i < n; i++) {
        rec[rec_len++] = data[i];
        uint8_t want = record_len(rec[0]);
        if (want == 0) { /* out of step: cannot happen on a lossless stream; resync */
            rec_len = 0;
            continue;
        }
        if (rec_len == want) {
            dispatch();
            rec_len = 0;
        }
    }
    return identified;
}

void sim_uart_rx(const uint8_t *data, size_t n) {
    if (identified)
        fw_rx_bytes(&device, data, n);
}

void sim_port_closed(void) {
    if (identified)
        fw_port_closed(&device);
}

uint8_t sim_state(void) { return last_state; }
bool sim_shutdown_requested(void) { return shutdown_requested; }

void hal_motor(int16_t command) {
    if (command == motor_sent)
        return; /* the bridge holds the last command (zero-order hold) */
    motor_sent = command;
    uint8_t r[3] = {'M'};
    put_u16(r + 1, (uint16_t)command);
    sim_bridge_send(r, sizeof r);
}

void hal_uart_write(const uint8_t *data, size_t n, int droppable) {
    sim_uart_send(data, n, droppable);
}

void hal_tick(uint64_t first_tick_us, uint32_t period_us) {
    uint8_t r[13] = {'T'};
    put_u64(r + 1, first_tick_us);
    put_u32(r + 9, period_us);
    sim_bridge_send(r, sizeof r);
}

uint64_t hal_now_us(void) { return now_us; }

void hal_status(uint8_t state, uint16_t faults, uint16_t rx_errors, uint8_t why) {
    last_state = state;
    /* only what the bridge needs: a change, or (lockstep) each accepted command */
    bool changed = !status_sent || state != sent_state || faults != sent_faults ||
                   rx_errors != sent_rx_errors;
    if (!changed && !(lockstep && (why & HAL_STATUS_COMMAND)))
        return;
    status_sent = true;
    sent_state = state;
    sent_faults = faults;
    sent_rx_errors = rx_errors;
    uint8_t r[11] = {'D', state};
    put_u16(r + 2, faults);
    put_u16(r + 4, rx_errors);
    r[6] = why;
    put_u32(r + 7, (uint32_t)now_us); /* the last sample seen: where in the tick grid it was */
    sim_bridge_send(r, sizeof r);
}
