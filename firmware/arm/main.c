/* The QEMU build: the portable core and the simulated board's HAL (sim/bridge.c) on QEMU's
 * mps2-an386. UART0 (CMSDK APB UART at 0x40004000) carries the protocol, UART1 (0x40005000)
 * the HAL stream to the physics bridge. The main loop drains both receivers and sleeps in WFI
 * until a receive interrupt, so the emulated CPU idles between bytes. */
#include <stdint.h>

#include "../sim/bridge.h"

typedef struct {
    volatile uint32_t DATA, STATE, CTRL, INTSTATUS, BAUDDIV;
} cmsdk_uart_t;

#define UART0 ((cmsdk_uart_t *)0x40004000u)
#define UART1 ((cmsdk_uart_t *)0x40005000u)
#define STATE_TX_FULL 1u
#define STATE_RX_FULL 2u
#define CTRL_TX_EN 1u
#define CTRL_RX_EN 2u
#define CTRL_RX_IRQ_EN 8u
#define INT_RX 2u
#define NVIC_ISER0 (*(volatile uint32_t *)0xE000E100u)

void uart_rx_irq(void);
void uart_rx_irq(void) { /* wake the main loop; it reads the data */
    UART0->INTSTATUS = INT_RX;
    UART1->INTSTATUS = INT_RX;
}

static void uart_init(cmsdk_uart_t *u) {
    u->BAUDDIV = 16; /* the smallest divisor the model accepts; the emulated line is not timed */
    u->CTRL = CTRL_TX_EN | CTRL_RX_EN | CTRL_RX_IRQ_EN;
}

static void uart_put(cmsdk_uart_t *u, const uint8_t *data, size_t n) {
    for (size_t i = 0; i < n; i++) {
        while (u->STATE & STATE_TX_FULL) {
        }
        u->DATA = data[i];
    }
}

void sim_uart_send(const uint8_t *data, size_t n, int droppable) {
    (void)droppable; /* the emulated UART never backs up */
    uart_put(UART0, data, n);
}

void sim_bridge_send(const uint8_t *data, size_t n) { uart_put(UART1, data, n); }

static int drain(cmsdk_uart_t *u, int protocol) {
    uint8_t buf[64];
    size_t n = 0;
    while (n < sizeof buf && (u->STATE & STATE_RX_FULL))
        buf[n++] = (uint8_t)u->DATA;
    if (n) {
        if (protocol)
            sim_uart_rx(buf, n);
        else
            sim_bridge_feed(buf, n);
    }
    return n != 0;
}

int main(void) {
    uart_init(UART0);
    uart_init(UART1);
    NVIC_ISER0 = (1u << 0) | (1u << 2);
    for (;;) {
        int busy = drain(UART1, 0); /* the timer first: a tick is latched before the input */
        busy |= drain(UART0, 1);
#ifndef FW_BUSY_POLL
        if (!busy) {
            __asm volatile("cpsid i");
            if (!(UART0->STATE & STATE_RX_FULL) && !(UART1->STATE & STATE_RX_FULL))
                __asm volatile("wfi");
            __asm volatile("cpsie i");
        }
#else
        (void)busy;
#endif
    }
}
