/* The hardware abstraction the portable core (firmware/core) runs on.
 *
 * The core calls the hal_* functions below; the board (or the host build, or the QEMU build)
 * calls the fw_* entry points of core/device.h: fw_rx_bytes() with bytes from the protocol
 * UART, fw_sample() from the control-tick timer interrupt with both encoders latched in the
 * same instant, and fw_port_closed()/fw_port_opened() when the host drops or raises DTR. */
#ifndef FW_HAL_H
#define FW_HAL_H

#include <stddef.h>
#include <stdint.h>

/* Drive the motor: signed 1/32767 of the driver's full scale toward +x, 0 = output off.
 * Called only with a value the core has range-checked (|command| <= command_limit). */
void hal_motor(int16_t command);

/* Queue one whole frame (COBS-encoded, delimiter included) on the protocol UART. A report
 * (droppable = 1) may be dropped when the transmit buffer is full; answers never. */
void hal_uart_write(const uint8_t *data, size_t n, int droppable);

/* Start the control-tick timer: first tick at first_tick_us on the device clock, then every
 * period_us; period_us = 0 stops it. */
void hal_tick(uint64_t first_tick_us, uint32_t period_us);

/* The device clock [us since boot]: a free-running counter that never wraps (extended to 64
 * bits in firmware). */
uint64_t hal_now_us(void);

/* Status for a board's LEDs or a simulator: the state, latched faults, rx_errors, and why it
 * is sent (HAL_STATUS_TICK after a tick, HAL_STATUS_COMMAND after an accepted FORCE_COMMAND,
 * HAL_STATUS_FRAME after any other host frame). */
enum { HAL_STATUS_TICK = 1, HAL_STATUS_COMMAND = 2, HAL_STATUS_FRAME = 4 };
void hal_status(uint8_t state, uint16_t faults, uint16_t rx_errors, uint8_t why);

#endif
