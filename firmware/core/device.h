/* The device side of protocol 3.0 (docs/protocol.md section 8): receiving (section 3.4), the
 * state machine (8.1), faults (8.2), the watchdog, the braking stop, the position limit and
 * the stuck-encoder checks (8.6), sessions (8.7). One static instance, fixed buffers. */
#ifndef FW_DEVICE_H
#define FW_DEVICE_H

#include <stdbool.h>
#include <stdint.h>

#include "proto.h"
#include "stops.h"

/* What a board knows about itself (DEVICE_INFO, and the motor rating CONFIGURE is checked
 * against). */
typedef struct {
    uint32_t device_id;
    uint32_t firmware_build;
    uint32_t pole_counts_per_rev; /* 0 = not known */
    uint32_t cart_counts_per_rev;
    uint16_t max_command;         /* the driver's rating: largest command_limit accepted */
} fw_identity_t;

#define FW_VERSION_MAJOR 0u
#define FW_VERSION_MINOR 3u
#define FW_VERSION_PATCH 0u

/* Inputs a sample carries beside the switches (section 8.2 bits 4, 6, 7). */
enum fw_input { IN_DRIVER_FAULT = 1u << 0, IN_ENCODER_ERROR = 1u << 1, IN_SELF_CHECK = 1u << 2 };

/* An end-stop, e-stop, driver or encoder fault may be cleared (and ARM accepted) once its
 * input has been inactive this long [us] (section 8.2). */
#define SWITCH_QUIET_US 10000u

typedef struct {
    uint32_t period_us, watchdog_us;
    uint16_t command_limit;
    int32_t position_min, position_max;
    uint16_t brake_command;
    uint32_t brake_decel;
    uint32_t stuck_window_us;
    uint16_t stuck_command;
} fw_config_t;

typedef struct {
    fw_identity_t id;
    uint8_t state;
    bool session_open;
    uint32_t session;
    uint16_t foreign_frames, rx_errors, seq;
    uint16_t faults;
    uint8_t switches, inputs;
    int16_t applied;
    uint16_t last_command_seq;
    uint64_t last_command_us;
    bool configured, ticking;
    fw_config_t cfg;
    cart_velocity_t velocity;
    encoder_watch_t watch;
    brake_t brake;
    uint8_t after_stop;
    bool resting;
    uint64_t rest_since_us;
    uint64_t input_quiet_since[5]; /* end-stop -x, +x, e-stop, driver, encoder */
    uint8_t rx[PROTO_RX_BUFFER_LEN];
    uint8_t rx_len;
    bool discarding;
} fw_device_t;

void fw_init(fw_device_t *d, const fw_identity_t *id);
/* Bytes from the protocol UART, in order, any chunking. */
void fw_rx_bytes(fw_device_t *d, const uint8_t *data, size_t n);
/* The control tick (tick = true: encoders latched at t_us) or a clock update with the live
 * inputs only (tick = false; e-stop, driver and encoder inputs are judged in every state). */
void fw_sample(fw_device_t *d, uint64_t t_us, int32_t pole, int32_t cart, uint8_t switches,
               uint8_t inputs, bool tick);
/* The host closed the port (USB: DTR dropped; a pty: no slave): the session ends. */
void fw_port_closed(fw_device_t *d);
/* The device shuts down (a braking stop if ARMED; the caller keeps ticking until STOPPING
 * ends). */
void fw_shutdown(fw_device_t *d);

#endif
