/* The simulated board's HAL: hal.h over one byte stream to the physics bridge
 * (envs/emulator/bridge.py), which steps the MuJoCo rig. The same code runs in the host build
 * (a socket) and in the QEMU build (UART1). Stream records, little-endian:
 *
 *   bridge -> firmware
 *     'I' u32 device_id, u32 pole_counts_per_rev, u32 cart_counts_per_rev, u16 max_command,
 *         u8 lockstep (once, first: what a real board has in flash; lockstep: report every
 *         accepted command)
 *     'S' u32 t_us (low 32 bits of the clock), i32 pole, i32 cart, u8 bits (0-2 switches,
 *         3-5 inputs, 7 a control tick with both encoders latched, else a clock update)
 *     'd' i8 pole step, i8 cart step, u16 time step [us], u8 bits: the same sample as an 'S'
 *         whose counts differ from the last sample's ('S' or 'd') by at most 127 and whose time
 *         is at most 65535 us later (6 bytes instead of 14: most ticks)
 *     'C' the host closed the port (DTR dropped)          'X' shut down (brake if ARMED)
 *   firmware -> bridge
 *     'M' i16 motor command (at once, when it changes)
 *     'T' u64 first_tick_us, u32 period_us (0 = stop the tick timer)
 *     'D' u8 state, u16 faults, u16 rx_errors, u8 why, u32 t_us (hal_status: on a change,
 *         and with lockstep after every accepted FORCE_COMMAND; t_us, the low 32 bits of the
 *         last sample's time, places the change in the tick grid)
 * Every record is short because the QEMU build's UARTs move one byte per emulator loop.
 */
#ifndef FW_SIM_BRIDGE_H
#define FW_SIM_BRIDGE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/* Provided by the platform (host or QEMU). */
void sim_bridge_send(const uint8_t *data, size_t n);
void sim_uart_send(const uint8_t *data, size_t n, int droppable);

/* Bytes from the bridge, any chunking. Returns false until the identity record came. */
bool sim_bridge_feed(const uint8_t *data, size_t n);
/* The state last reported through hal_status (the platform's main loop may exit once a
 * shut-down stop has ended). */
uint8_t sim_state(void);
bool sim_shutdown_requested(void);
/* Bytes from the protocol UART; the host closed the port (the host build sees the pty hang
 * up itself; the QEMU build gets a 'C' record). */
void sim_uart_rx(const uint8_t *data, size_t n);
void sim_port_closed(void);

#endif
