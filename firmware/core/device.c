/* Protocol 3.0, device side: receiving, the state machine, faults and stops
 * (docs/protocol.md sections 3.4 and 8). Mirrors envs/emulator/device.py, link.py and
 * stopping.py rule for rule; every branch is reachable from tests/test_firmware*.py. */
#include "device.h"

#include <math.h>
#include <string.h>

#include "../hal.h"

/* Faults after which braking is impossible: motor off, the cart coasts (section 8.6). */
#define COAST_FAULTS (F_END_STOP_NEG | F_END_STOP_POS | F_DRIVER | F_ESTOP | F_ENCODER | F_CART_STUCK)

enum { Q_NEG = 0, Q_POS, Q_ESTOP, Q_DRIVER, Q_ENCODER };

static void set_state(fw_device_t *d, uint8_t s) { d->state = s; }

static void motor(fw_device_t *d, int16_t command) {
    d->applied = command;
    hal_motor(command);
}

static void ticks_stop(fw_device_t *d) {
    if (d->ticking)
        hal_tick(0, 0);
    d->ticking = false;
}

/* -- sending ------------------------------------------------------------------------------- */

static void send(fw_device_t *d, uint8_t *payload, size_t n, int droppable) {
    uint8_t out[PROTO_MAX_ENCODED_LEN + 1];
    put_u16(payload + 1, d->seq++);
    size_t len = proto_wire(payload, n, out);
    hal_uart_write(out, len, droppable);
}

static void send_ack(fw_device_t *d, uint8_t type, uint16_t seq) {
    uint8_t p[6] = {MSG_ACK};
    p[3] = type;
    put_u16(p + 4, seq);
    send(d, p, sizeof p, 0);
}

static void send_nack(fw_device_t *d, uint8_t type, uint16_t seq, uint8_t code, uint32_t detail) {
    uint8_t p[11] = {MSG_NACK};
    p[3] = type;
    put_u16(p + 4, seq);
    p[6] = code;
    put_u32(p + 7, detail);
    send(d, p, sizeof p, 0);
}

static void send_report(fw_device_t *d, uint64_t t_us, int32_t pole, int32_t cart) {
    uint8_t p[31] = {MSG_STATE_REPORT};
    put_u64(p + 3, t_us);
    put_u32(p + 11, (uint32_t)pole);
    put_u32(p + 15, (uint32_t)cart);
    put_u16(p + 19, (uint16_t)d->applied);
    put_u16(p + 21, d->last_command_seq);
    put_u16(p + 23, d->faults);
    p[25] = d->switches;
    p[26] = d->state;
    put_u16(p + 27, d->rx_errors);
    put_u16(p + 29, d->foreign_frames);
    send(d, p, sizeof p, 1);
}

/* -- stops (section 8.6) -------------------------------------------------------------------- */

static void end_stop(fw_device_t *d) {
    motor(d, 0);
    set_state(d, d->after_stop);
    if (d->after_stop == ST_UNCONFIGURED)
        ticks_stop(d);
}

static void begin_stop(fw_device_t *d, uint64_t now, bool blind, double blind_velocity) {
    if (blind) {
        brake_start_blind(&d->brake, d->cfg.brake_command, d->cfg.brake_decel, now, blind_velocity);
        d->after_stop = ST_DISARMED;
        set_state(d, ST_STOPPING);
        motor(d, brake_command(&d->brake, blind_velocity));
        return;
    }
    double v = d->velocity.value;
    brake_start(&d->brake, d->cfg.brake_command, d->cfg.brake_decel, now, v, d->resting,
                d->rest_since_us);
    d->after_stop = ST_DISARMED;
    set_state(d, ST_STOPPING);
    motor(d, brake_command(&d->brake, v));
}

/* Latch a fault; any fault ends ARMED: a braking stop, or motor off for a coasting fault (also
 * during a stop). A cart encoder found stuck while ARMED first brakes blind. */
static void latch(fw_device_t *d, uint16_t fault, uint64_t now) {
    d->faults |= fault;
    if (fault == F_CART_STUCK && d->state == ST_ARMED) {
        begin_stop(d, now, true, watch_velocity_guess(&d->watch));
    } else if (fault & COAST_FAULTS) {
        if (d->state == ST_STOPPING)
            end_stop(d);
        motor(d, 0);
        if (d->state == ST_ARMED)
            set_state(d, ST_DISARMED);
    } else if (d->state == ST_ARMED) {
        begin_stop(d, now, false, 0.0);
    }
}

/* To UNCONFIGURED (no ticks) now, or when the stop under way ends. */
static void end_session(fw_device_t *d) {
    if (d->state == ST_STOPPING) {
        d->after_stop = ST_UNCONFIGURED;
        return;
    }
    motor(d, 0);
    set_state(d, ST_UNCONFIGURED);
    ticks_stop(d);
}

/* -- host messages (section 8.1) ------------------------------------------------------------ */

static void on_hello(fw_device_t *d, const uint8_t *f, uint16_t seq, uint64_t now) {
    uint8_t major = f[3], minor = f[4];
    uint32_t nonce = get_u32(f + 5);
    (void)minor;
    if (d->state == ST_ARMED)
        begin_stop(d, now, false, 0.0); /* a host that restarted: brake, then UNCONFIGURED */
    end_session(d);
    if (major != PROTO_MAJOR || nonce == 0) {
        d->session_open = false;
        d->session = 0;
        if (major != PROTO_MAJOR)
            send_nack(d, MSG_HELLO, seq, NACK_INCOMPATIBLE_VERSION, PROTO_MAJOR + 256u * PROTO_MINOR);
        else
            send_nack(d, MSG_HELLO, seq, NACK_WRONG_SESSION, 0);
        return;
    }
    d->session_open = true;
    d->session = nonce;
    d->foreign_frames = 0;
    uint8_t p[30] = {MSG_DEVICE_INFO};
    put_u16(p + 3, seq);
    p[5] = PROTO_MAJOR;
    p[6] = PROTO_MINOR;
    p[7] = FW_VERSION_MAJOR;
    p[8] = FW_VERSION_MINOR;
    p[9] = FW_VERSION_PATCH;
    put_u32(p + 10, d->id.firmware_build);
    put_u32(p + 14, d->id.device_id);
    put_u32(p + 18, d->id.pole_counts_per_rev);
    put_u32(p + 22, d->id.cart_counts_per_rev);
    put_u32(p + 26, nonce);
    send(d, p, sizeof p, 0);
}

static void read_config(const uint8_t *f, fw_config_t *c, uint32_t *pole_cpr, uint32_t *cart_cpr) {
    c->period_us = get_u32(f + 3);
    c->watchdog_us = get_u32(f + 7);
    c->command_limit = get_u16(f + 11);
    *pole_cpr = get_u32(f + 13);
    *cart_cpr = get_u32(f + 17);
    c->position_min = get_i32(f + 21);
    c->position_max = get_i32(f + 25);
    c->brake_command = get_u16(f + 29);
    c->brake_decel = get_u32(f + 31);
    c->stuck_window_us = get_u32(f + 35);
    c->stuck_command = get_u16(f + 39);
}

/* Index (section 7, CONFIGURE) of the first field out of range, else 0. */
static uint32_t bad_config_field(const fw_device_t *d, const fw_config_t *c) {
    if (c->period_us < PERIOD_US_MIN || c->period_us > PERIOD_US_MAX) return 1;
    if (c->watchdog_us < 2u * c->period_us || c->watchdog_us > WATCHDOG_US_MAX) return 2;
    if (c->command_limit < 1 || c->command_limit > d->id.max_command) return 3;
    if (!(c->position_min < c->position_max)) return 7;
    if (c->brake_command < 1 || c->brake_command > c->command_limit) return 8;
    if (c->brake_decel < 1) return 9;
    if (c->stuck_window_us < 2u * c->period_us || c->stuck_window_us > WATCHDOG_US_MAX) return 10;
    if (c->stuck_command < 1) return 11;
    return 0;
}

static void on_configure(fw_device_t *d, const uint8_t *f, uint16_t seq, uint64_t now) {
    if (d->state == ST_ARMED)
        return send_nack(d, MSG_CONFIGURE, seq, NACK_BAD_STATE, d->state);
    fw_config_t c;
    uint32_t pole_cpr, cart_cpr;
    read_config(f, &c, &pole_cpr, &cart_cpr);
    uint32_t bad = bad_config_field(d, &c);
    if (bad)
        return send_nack(d, MSG_CONFIGURE, seq, NACK_BAD_CONFIG, bad);
    if (pole_cpr && d->id.pole_counts_per_rev && pole_cpr != d->id.pole_counts_per_rev)
        return send_nack(d, MSG_CONFIGURE, seq, NACK_CONFIG_MISMATCH, d->id.pole_counts_per_rev);
    if (cart_cpr && d->id.cart_counts_per_rev && cart_cpr != d->id.cart_counts_per_rev)
        return send_nack(d, MSG_CONFIGURE, seq, NACK_CONFIG_MISMATCH, d->id.cart_counts_per_rev);
    bool restart = !d->ticking || c.period_us != d->cfg.period_us;
    d->cfg = c;
    d->configured = true;
    watch_init(&d->watch, c.stuck_window_us, c.stuck_command, c.brake_command, c.brake_decel,
               c.command_limit);
    if (restart) {
        d->ticking = true;
        hal_tick(now + c.period_us, c.period_us);
    }
    if (d->state == ST_STOPPING) {
        d->after_stop = ST_DISARMED; /* the stop goes on with the settings it started with */
    } else {
        velocity_reset(&d->velocity);
        d->resting = false;
        set_state(d, ST_DISARMED);
    }
    send_ack(d, MSG_CONFIGURE, seq);
}

static void on_arm(fw_device_t *d, uint16_t seq, uint64_t now) {
    if (d->state != ST_DISARMED)
        return send_nack(d, MSG_ARM, seq, NACK_BAD_STATE, d->state);
    if (d->faults)
        return send_nack(d, MSG_ARM, seq, NACK_FAULT_LATCHED, d->faults);
    if (d->switches)
        return send_nack(d, MSG_ARM, seq, NACK_END_STOP_ACTIVE, d->switches);
    motor(d, 0);
    d->last_command_us = now; /* the ARM counts as a command 0 for the watchdog */
    watch_reset(&d->watch);
    set_state(d, ST_ARMED);
    send_ack(d, MSG_ARM, seq);
}

/* Returns true if the command was applied (the watchdog fed). */
static bool on_force_command(fw_device_t *d, const uint8_t *f, uint16_t seq, uint64_t now) {
    int16_t command = get_i16(f + 3);
    if (d->state != ST_ARMED) {
        send_nack(d, MSG_FORCE_COMMAND, seq, NACK_NOT_ARMED, d->state);
        return false;
    }
    int32_t mag = command < 0 ? -(int32_t)command : command;
    if (mag > d->cfg.command_limit) { /* -32768 included: never applied */
        latch(d, F_COMMAND_RANGE, now);
        send_nack(d, MSG_FORCE_COMMAND, seq, NACK_OUT_OF_RANGE, d->cfg.command_limit);
        return false;
    }
    motor(d, command);
    d->last_command_seq = seq;
    d->last_command_us = now;
    return true;
}

/* Which latched bits may clear: an input fault once its input has been quiet for
 * SWITCH_QUIET_US; every other fault (an event, not a condition) at once. */
static uint16_t clearable(const fw_device_t *d, uint16_t mask, uint64_t now) {
    static const uint16_t bits[5] = {F_END_STOP_NEG, F_END_STOP_POS, F_ESTOP, F_DRIVER, F_ENCODER};
    uint16_t c = d->faults & mask;
    for (int i = 0; i < 5; i++) {
        bool active = i < 3 ? (d->switches >> i) & 1u
                            : (d->inputs & (i == Q_DRIVER ? IN_DRIVER_FAULT : IN_ENCODER_ERROR));
        if ((c & bits[i]) && (active || now - d->input_quiet_since[i] < SWITCH_QUIET_US))
            c &= (uint16_t)~bits[i];
    }
    return c;
}

static void on_clear_fault(fw_device_t *d, const uint8_t *f, uint16_t seq, uint64_t now) {
    uint16_t mask = get_u16(f + 3);
    d->faults &= (uint16_t)~clearable(d, mask, now);
    uint16_t remaining = d->faults & mask;
    if (remaining)
        return send_nack(d, MSG_CLEAR_FAULT, seq, NACK_FAULT_PERSISTS, remaining);
    send_ack(d, MSG_CLEAR_FAULT, seq);
}

static void on_heartbeat(fw_device_t *d, uint16_t seq, uint64_t now) {
    uint8_t p[17] = {MSG_DEVICE_HEARTBEAT};
    put_u16(p + 3, seq);
    put_u64(p + 5, now);
    p[13] = d->state;
    put_u16(p + 14, d->faults);
    p[16] = d->switches; /* live in every state: the HAL samples them before CONFIGURE too */
    send(d, p, sizeof p, 0);
}

static void handle(fw_device_t *d, const uint8_t *f, uint8_t type, uint16_t seq) {
    uint64_t now = hal_now_us();
    switch (type) {
    case MSG_HELLO: on_hello(d, f, seq, now); break;
    case MSG_CONFIGURE: on_configure(d, f, seq, now); break;
    case MSG_ARM: on_arm(d, seq, now); break;
    case MSG_DISARM:
        if (d->state == ST_ARMED)
            begin_stop(d, now, false, 0.0);
        send_ack(d, MSG_DISARM, seq);
        break;
    case MSG_FORCE_COMMAND:
        if (on_force_command(d, f, seq, now))
            return hal_status(d->state, d->faults, d->rx_errors, HAL_STATUS_COMMAND);
        break;
    case MSG_HEARTBEAT: on_heartbeat(d, seq, now); break;
    case MSG_CLEAR_FAULT: on_clear_fault(d, f, seq, now); break;
    default: break;
    }
    hal_status(d->state, d->faults, d->rx_errors, HAL_STATUS_FRAME);
}

/* -- receiving (section 3.4) ---------------------------------------------------------------- */

static void rx_error(fw_device_t *d) { d->rx_errors++; }

static void receive_frame(fw_device_t *d, const uint8_t *enc, size_t n) {
    uint8_t f[PROTO_MAX_ENCODED_LEN];
    if (n > PROTO_MAX_ENCODED_LEN)
        return rx_error(d);
    int len = cobs_decode(enc, n, f, sizeof f);
    if (len < 0)
        return rx_error(d);
    if ((size_t)len < PROTO_HEADER_LEN + PROTO_CRC_LEN)
        return rx_error(d);
    size_t body = (size_t)len - PROTO_CRC_LEN;
    if (get_u32(f + body) != crc32c(f, body))
        return rx_error(d);
    uint8_t type = f[0];
    uint16_t seq = get_u16(f + 1);
    if (type & 0x80u) /* a device frame (echo, loop-back): never answered */
        return rx_error(d);
    uint8_t want = proto_frame_len(type);
    if (want == 0) {
        rx_error(d);
        return send_nack(d, type, seq, NACK_UNKNOWN_TYPE, 0);
    }
    if ((size_t)len != want) {
        rx_error(d);
        return send_nack(d, type, seq, NACK_BAD_LENGTH, (uint32_t)len);
    }
    if (type != MSG_HELLO && (!d->session_open || get_u32(f + body - 4) != d->session)) {
        d->foreign_frames++;
        send_nack(d, type, seq, NACK_WRONG_SESSION, 0);
        return hal_status(d->state, d->faults, d->rx_errors, HAL_STATUS_FRAME);
    }
    handle(d, f, type, seq);
}

void fw_rx_bytes(fw_device_t *d, const uint8_t *data, size_t n) {
    for (size_t i = 0; i < n; i++) {
        uint8_t b = data[i];
        if (b == 0) {
            if (!d->discarding && d->rx_len)
                receive_frame(d, d->rx, d->rx_len);
            d->rx_len = 0;
            d->discarding = false; /* the end of an over-long run, already counted */
            continue;
        }
        if (d->discarding)
            continue;
        if (d->rx_len >= PROTO_MAX_ENCODED_LEN) { /* a run of more than 65 bytes: one error */
            rx_error(d);
            d->discarding = true;
            d->rx_len = 0;
            continue;
        }
        d->rx[d->rx_len++] = b;
    }
}

/* -- the tick ------------------------------------------------------------------------------- */

/* Input faults, judged on every sample in every state (section 8.2): e-stop, driver, encoder;
 * and when each input went quiet (for CLEAR_FAULT and ARM). */
static void inputs(fw_device_t *d, uint64_t t, uint8_t switches, uint8_t in) {
    uint8_t was_sw = d->switches, was_in = d->inputs;
    for (int i = 0; i < 3; i++)
        if (((was_sw >> i) & 1u) && !((switches >> i) & 1u))
            d->input_quiet_since[i] = t;
    if ((was_in & IN_DRIVER_FAULT) && !(in & IN_DRIVER_FAULT))
        d->input_quiet_since[Q_DRIVER] = t;
    if ((was_in & IN_ENCODER_ERROR) && !(in & IN_ENCODER_ERROR))
        d->input_quiet_since[Q_ENCODER] = t;
    d->switches = switches;
    d->inputs = in;
    if (switches & SW_ESTOP)
        latch(d, F_ESTOP, t);
    if (in & IN_DRIVER_FAULT)
        latch(d, F_DRIVER, t);
    if (in & IN_ENCODER_ERROR)
        latch(d, F_ENCODER, t);
    if ((in & IN_SELF_CHECK) && !(d->faults & F_INTERNAL))
        latch(d, F_INTERNAL, t);
}

static void track_rest(fw_device_t *d, uint64_t t, double v) {
    if (fabs(v) > rest_speed(d->cfg.brake_decel)) {
        d->resting = false;
    } else if (!d->resting) {
        d->resting = true;
        d->rest_since_us = t;
    }
}

static const uint16_t stuck_fault[5] = {0, F_CART_STUCK, F_CART_STUCK, F_CART_STUCK, F_POLE_STUCK};

/* The position limit (ARMED) and the stuck-encoder checks (ARMED and STOPPING). */
static void device_checks(fw_device_t *d, uint64_t t, int32_t pole, int32_t cart, double v) {
    if (d->state == ST_ARMED) {
        double stop = predicted_stop(cart, v, d->cfg.brake_decel);
        if (!((double)d->cfg.position_min <= stop && stop <= (double)d->cfg.position_max)) {
            latch(d, F_POSITION_LIMIT, t);
            return;
        }
    }
    enum stuck_found found = watch_update(&d->watch, t, pole, cart, d->applied, v);
    if (found != STUCK_NONE && !(d->faults & stuck_fault[found]))
        latch(d, stuck_fault[found], t);
}

static void tick(fw_device_t *d, uint64_t t, int32_t pole, int32_t cart) {
    double v = velocity_update(&d->velocity, t, cart);
    track_rest(d, t, v);
    if (d->state == ST_ARMED || d->state == ST_STOPPING) {
        if (d->switches & SW_END_STOP_NEG)
            latch(d, F_END_STOP_NEG, t);
        if (d->switches & SW_END_STOP_POS)
            latch(d, F_END_STOP_POS, t);
        if (d->state == ST_ARMED && t - d->last_command_us > d->cfg.watchdog_us)
            latch(d, F_WATCHDOG, t);
        if (d->state == ST_ARMED || d->state == ST_STOPPING)
            device_checks(d, t, pole, cart, v);
        if (d->state == ST_STOPPING) {
            if (brake_finished(&d->brake, t, v) == BRAKE_GO_ON)
                motor(d, brake_command(&d->brake, v));
            else
                end_stop(d);
        }
    }
    send_report(d, t, pole, cart);
}

void fw_sample(fw_device_t *d, uint64_t t_us, int32_t pole, int32_t cart, uint8_t switches,
               uint8_t in, bool is_tick) {
    inputs(d, t_us, switches, in);
    if (is_tick && d->ticking)
        tick(d, t_us, pole, cart);
    hal_status(d->state, d->faults, d->rx_errors, is_tick ? HAL_STATUS_TICK : 0);
}

void fw_port_closed(fw_device_t *d) {
    if (d->state == ST_ARMED)
        latch(d, F_HOST_CLOSED, hal_now_us());
    end_session(d);
    d->session_open = false;
    d->session = 0;
    d->rx_len = 0;
    d->discarding = false;
    hal_status(d->state, d->faults, d->rx_errors, HAL_STATUS_FRAME);
}

void fw_shutdown(fw_device_t *d) {
    if (d->state == ST_ARMED)
        begin_stop(d, hal_now_us(), false, 0.0);
    hal_status(d->state, d->faults, d->rx_errors, HAL_STATUS_FRAME);
}

void fw_init(fw_device_t *d, const fw_identity_t *id) {
    memset(d, 0, sizeof *d);
    d->id = *id;
    d->state = ST_UNCONFIGURED;
    d->after_stop = ST_DISARMED;
    hal_motor(0);
    static const uint8_t zero = 0;
    hal_uart_write(&zero, 1, 0); /* a 0x00 precedes the first frame (section 3.1) */
}
