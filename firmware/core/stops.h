/* The device's own stops and encoder checks (docs/protocol.md section 8.6), on device ticks:
 * the cart-velocity estimate, the braking stop, the predicted stopping point and the
 * stuck-encoder detectors. The same arithmetic as envs/emulator/stops.py (double precision, so
 * that both implementations take the same decisions on the same counts). */
#ifndef FW_STOPS_H
#define FW_STOPS_H

#include <stdbool.h>
#include <stdint.h>

#define VELOCITY_WINDOW_US 4000u   /* span of the finite difference */
#define VELOCITY_SAMPLES 16u       /* >= 4 ms / 500 us + 2 */
#define BRAKE_LINEAR_S 0.025       /* proportional below brake_decel * 25 ms */
#define REST_SPEED_S 0.002         /* at rest: |v| <= brake_decel * 2 ms ... */
#define REST_HOLD_US 20000u        /* ... held 20 ms */
#define BRAKE_TIMEOUT_BASE_US 250000.0
#define BRAKE_TIMEOUT_MAX_US 3000000.0
#define ACCEL_BOUND_FACTOR 4.0
#define MOTION_STAND_US 10000u
#define IMPULSE_US 50000.0
#define POLE_REVERSAL_COUNTS 3

/* Cart velocity [counts/s]: (c_k - c_j) / (t_k - t_j), j the oldest sample not older than
 * 4 ms (at least the previous tick). */
typedef struct {
    uint64_t t[VELOCITY_SAMPLES];
    int32_t c[VELOCITY_SAMPLES];
    uint8_t head, count;
    double value;
} cart_velocity_t;

void velocity_reset(cart_velocity_t *v);
double velocity_update(cart_velocity_t *v, uint64_t t_us, int32_t counts);

double rest_speed(uint32_t brake_decel);
double predicted_stop(int32_t counts, double velocity, uint32_t brake_decel);

enum brake_end { BRAKE_GO_ON = 0, BRAKE_REST, BRAKE_TIMEOUT, BRAKE_BLIND };

/* One braking stop (closed loop on the velocity estimate) or, blind, the open-loop stop of a
 * cart whose encoder is lost (-sign(v) brake_command for the time 2 * brake_decel takes). */
typedef struct {
    bool blind;
    uint16_t brake_command;
    uint32_t brake_decel;
    uint64_t started_us;
    uint64_t timeout_us;
    double v_lin, v_rest;
    bool resting;
    uint64_t rest_since_us;
    int16_t blind_command;
} brake_t;

void brake_start(brake_t *b, uint16_t brake_command, uint32_t brake_decel, uint64_t t_us,
                 double velocity, bool resting, uint64_t rest_since_us);
void brake_start_blind(brake_t *b, uint16_t brake_command, uint32_t brake_decel, uint64_t t_us,
                       double velocity);
int16_t brake_command(const brake_t *b, double velocity);
enum brake_end brake_finished(brake_t *b, uint64_t t_us, double velocity);

enum stuck_found { STUCK_NONE = 0, STUCK_CART_LOAD, STUCK_CART_MOTION, STUCK_CART_BALANCE,
                   STUCK_POLE };

typedef struct {
    uint32_t window_us;
    uint16_t stuck_command;
    double dv, gain, motion_speed, impulse_limit;
    bool started;
    int32_t cart;
    uint64_t cart_since, load_since, last_t;
    int load_sign;
    double excess, change_speed, change_velocity, impulse;
    int32_t pole;
    bool have_v_range;
    double v_lo, v_hi;
    int32_t pole_extreme;
    int pole_dir;
    uint8_t reversals;          /* 0, 1 or 2: only the newest two matter */
    uint64_t reversal_t[2];     /* [0] newest */
} encoder_watch_t;

void watch_init(encoder_watch_t *w, uint32_t stuck_window_us, uint16_t stuck_command,
                uint16_t brake_command, uint32_t brake_decel, uint16_t command_limit);
void watch_reset(encoder_watch_t *w); /* at ARM: nothing known before the next tick */
enum stuck_found watch_update(encoder_watch_t *w, uint64_t t_us, int32_t pole, int32_t cart,
                              int16_t command, double velocity);
double watch_velocity_guess(const encoder_watch_t *w);

#endif
