/* hal.h for the simulated board: records to and from the physics bridge (see bridge.h). */
#include "bridge.h"

#include "../core/device.h"
#include "../hal.h"

static fw_device_t device;
static bool identified, shutdown_requested;
static uint64_t now_us;
static uint8_t last_state;
static uint8_t rec[32];
static uint8_t rec_len;

static uint8_t record_len(uint8_t kind) {
    switch (kind) {
    case 'I': return 15;
    case 'S': return 20;
    case 'C': case 'X': return 1;
    default: return 0;
    }
}

static void dispatch(void) {
    const uint8_t *r = rec;
    switch (r[0]) {
    case 'I': {
        fw_identity_t id = {get_u32(r + 1), 0xF1A70002u, get_u32(r + 5), get_u32(r + 9),
                            get_u16(r + 13)};
        fw_init(&device, &id);
        identified = true;
        break;
    }
    case 'S':
        if (!identified)
            break;
        now_us = get_u64(r + 1);
        fw_sample(&device, now_us, get_i32(r + 9), get_i32(r + 13), r[17], r[18], r[19] != 0);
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
    uint8_t r[7] = {'D', state};
    put_u16(r + 2, faults);
    put_u16(r + 4, rx_errors);
    r[6] = why;
    last_state = state;
    sim_bridge_send(r, sizeof r);
}
