/* Section 8.6 arithmetic: velocity estimate, brake law, rest and time-out, stuck encoders. */
#include "stops.h"

#include <math.h>

void velocity_reset(cart_velocity_t *v) {
    v->head = 0;
    v->count = 0;
    v->value = 0.0;
}

/* Oldest kept sample is at index (head - count) mod N; newest at head - 1. */
static uint8_t slot(const cart_velocity_t *v, uint8_t age_from_oldest) {
    return (uint8_t)((v->head + VELOCITY_SAMPLES - v->count + age_from_oldest) % VELOCITY_SAMPLES);
}

double velocity_update(cart_velocity_t *v, uint64_t t_us, int32_t counts) {
    v->t[v->head] = t_us;
    v->c[v->head] = counts;
    v->head = (uint8_t)((v->head + 1u) % VELOCITY_SAMPLES);
    if (v->count < VELOCITY_SAMPLES)
        v->count++;
    /* drop the oldest while the next one is itself at least the window old */
    while (v->count > 2 && t_us - v->t[slot(v, 1)] >= VELOCITY_WINDOW_US)
        v->count--;
    uint8_t o = slot(v, 0);
    uint64_t t0 = v->t[o];
    v->value = t_us > t0 ? (double)(counts - v->c[o]) * 1e6 / (double)(t_us - t0) : 0.0;
    return v->value;
}

double rest_speed(uint32_t brake_decel) {
    double s = (double)brake_decel * REST_SPEED_S;
    return s > 1.0 ? s : 1.0;
}

double predicted_stop(int32_t counts, double velocity, uint32_t brake_decel) {
    return (double)counts + velocity * fabs(velocity) / (2.0 * (double)brake_decel);
}

void brake_start(brake_t *b, uint16_t brake_command, uint32_t brake_decel, uint64_t t_us,
                 double velocity, bool resting, uint64_t rest_since_us) {
    double decel = (double)brake_decel;
    b->blind = false;
    b->brake_command = brake_command;
    b->brake_decel = brake_decel;
    b->started_us = t_us;
    b->v_lin = decel * BRAKE_LINEAR_S > 1.0 ? decel * BRAKE_LINEAR_S : 1.0;
    b->v_rest = rest_speed(brake_decel);
    double timeout = BRAKE_TIMEOUT_BASE_US + 2e6 * fabs(velocity) / decel;
    b->timeout_us = (uint64_t)(timeout < BRAKE_TIMEOUT_MAX_US ? timeout : BRAKE_TIMEOUT_MAX_US);
    b->resting = resting;
    b->rest_since_us = rest_since_us;
}

void brake_start_blind(brake_t *b, uint16_t brake_command, uint32_t brake_decel, uint64_t t_us,
                       double velocity) {
    b->blind = true;
    b->brake_command = brake_command;
    b->brake_decel = brake_decel;
    b->started_us = t_us;
    b->blind_command = velocity > 0 ? (int16_t)-brake_command : (int16_t)brake_command;
    b->timeout_us = (uint64_t)(1e6 * fabs(velocity) / (2.0 * (double)brake_decel));
}

int16_t brake_command(const brake_t *b, double velocity) {
    if (b->blind)
        return b->blind_command;
    double lim = (double)b->brake_command;
    double u = -lim * velocity / b->v_lin;
    if (u > lim) u = lim;
    if (u < -lim) u = -lim;
    return (int16_t)nearbyint(u); /* round half to even, as the emulator's round() */
}

enum brake_end brake_finished(brake_t *b, uint64_t t_us, double velocity) {
    if (b->blind)
        return t_us - b->started_us >= b->timeout_us ? BRAKE_BLIND : BRAKE_GO_ON;
    if (fabs(velocity) <= b->v_rest) {
        if (!b->resting) {
            b->resting = true;
            b->rest_since_us = t_us;
        }
        if (t_us - b->rest_since_us >= REST_HOLD_US)
            return BRAKE_REST;
    } else {
        b->resting = false;
    }
    if (t_us - b->started_us >= b->timeout_us)
        return BRAKE_TIMEOUT;
    return BRAKE_GO_ON;
}

void watch_init(encoder_watch_t *w, uint32_t stuck_window_us, uint16_t stuck_command,
                uint16_t brake_command, uint32_t brake_decel, uint16_t command_limit) {
    double full = command_limit > brake_command ? command_limit : brake_command;
    double decel = (double)brake_decel;
    w->window_us = stuck_window_us;
    w->stuck_command = stuck_command;
    w->dv = (double)stuck_window_us * 1e-6 * decel * (double)stuck_command / (double)brake_command;
    w->gain = 2.0 * decel / (double)brake_command;
    double accel = ACCEL_BOUND_FACTOR * decel * full / (double)brake_command;
    w->motion_speed = 2.0 * (accel * VELOCITY_WINDOW_US * 1e-6 + sqrt(2.0 * accel));
    w->impulse_limit = (double)stuck_command * IMPULSE_US;
    watch_reset(w);
}

void watch_reset(encoder_watch_t *w) { w->started = false; }

static void watch_start(encoder_watch_t *w, uint64_t t_us, int32_t pole, int32_t cart) {
    w->started = true;
    w->cart = cart;
    w->cart_since = t_us;
    w->load_sign = 0;
    w->load_since = t_us;
    w->excess = 0.0;
    w->last_t = t_us;
    w->change_speed = 0.0;
    w->change_velocity = 0.0;
    w->impulse = 0.0;
    w->pole = pole;
    w->have_v_range = false;
    w->pole_extreme = pole;
    w->pole_dir = 0;
    w->reversals = 0;
}

/* Direction reversals of the pole, with a hysteresis of POLE_REVERSAL_COUNTS. */
static void track_pole(encoder_watch_t *w, uint64_t t_us, int32_t pole) {
    int64_t d = (int64_t)pole - w->pole_extreme;
    if (w->pole_dir == 0) {
        if (d >= POLE_REVERSAL_COUNTS || d <= -POLE_REVERSAL_COUNTS) {
            w->pole_dir = d > 0 ? 1 : -1;
            w->pole_extreme = pole;
        }
    } else if (d * w->pole_dir > 0) {
        w->pole_extreme = pole;
    } else if (d >= POLE_REVERSAL_COUNTS || d <= -POLE_REVERSAL_COUNTS) {
        w->pole_dir = -w->pole_dir;
        w->pole_extreme = pole;
        w->reversal_t[1] = w->reversal_t[0];
        w->reversal_t[0] = t_us;
        if (w->reversals < 2)
            w->reversals++;
    }
}

static void track_cart(encoder_watch_t *w, uint64_t t_us, int32_t cart, int16_t command,
                       double velocity, bool moved) {
    if (moved) {
        w->cart = cart;
        w->cart_since = t_us;
        w->change_speed = fabs(velocity);
        w->change_velocity = velocity;
        w->impulse = 0.0;
        w->reversals = 0;
    } else {
        w->impulse += (double)command * (double)(t_us - w->last_t);
    }
    int mag = command < 0 ? -command : command;
    int sign = mag >= w->stuck_command ? (command > 0) - (command < 0) : 0;
    if (sign != w->load_sign || moved) {
        w->load_sign = sign;
        w->load_since = t_us;
        w->excess = 0.0;
    } else if (sign) {
        w->excess += (double)(mag - w->stuck_command) * (double)(t_us - w->last_t);
    }
    w->last_t = t_us;
}

enum stuck_found watch_update(encoder_watch_t *w, uint64_t t_us, int32_t pole, int32_t cart,
                              int16_t command, double velocity) {
    if (!w->started)
        watch_start(w, t_us, pole, cart);
    bool moved = cart != w->cart;
    track_cart(w, t_us, cart, command, velocity, moved);
    track_pole(w, t_us, pole);
    if (pole != w->pole) {
        w->pole = pole;
        w->have_v_range = false;
    }
    /* a velocity change counts against the pole only at ticks where the cart count moved */
    if (moved || !w->have_v_range) {
        if (!w->have_v_range) {
            w->v_lo = w->v_hi = velocity;
            w->have_v_range = true;
        }
        if (velocity < w->v_lo) w->v_lo = velocity;
        if (velocity > w->v_hi) w->v_hi = velocity;
    }
    uint64_t win = w->window_us;
    if (w->load_sign && (t_us - w->load_since >= win || w->excess >= w->impulse_limit))
        return STUCK_CART_LOAD;
    if (w->change_speed >= w->motion_speed && t_us - w->cart_since >= MOTION_STAND_US)
        return STUCK_CART_MOTION;
    if (t_us - w->cart_since >= win) {
        uint8_t recent = 0;
        for (uint8_t i = 0; i < w->reversals; i++)
            if (t_us - w->reversal_t[i] <= win)
                recent++;
        if (recent >= 2)
            return STUCK_CART_BALANCE;
    }
    if (w->v_hi - w->v_lo > w->dv)
        return STUCK_POLE;
    return STUCK_NONE;
}

double watch_velocity_guess(const encoder_watch_t *w) {
    return w->change_velocity + w->gain * w->impulse * 1e-6;
}
