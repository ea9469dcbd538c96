/* Cortex-M4 start-up for QEMU's mps2-an386: vector table, .data copy, .bss clear, FPU on. */
#include <stdint.h>

extern uint32_t _data_load, _data_start, _data_end, _bss_start, _bss_end, _stack_top;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void uart_rx_irq(void);

void Default_Handler(void) {
    for (;;) {
    }
}

void Reset_Handler(void) {
    uint32_t *src = &_data_load, *dst = &_data_start;
    while (dst < &_data_end)
        *dst++ = *src++;
    for (dst = &_bss_start; dst < &_bss_end;)
        *dst++ = 0;
    /* CPACR: full access to CP10 and CP11 (the FPU) before any floating-point instruction */
    *(volatile uint32_t *)0xE000ED88u |= (0xFu << 20);
    __asm volatile("dsb\n isb");
    main();
    for (;;) {
    }
}

/* 16 system exceptions, then the external interrupts: 0 UART0 RX, 2 UART1 RX (QEMU mps2). */
__attribute__((section(".vectors"), used)) static void (*const vectors[16 + 8])(void) = {
    (void (*)(void))(&_stack_top), Reset_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, 0, 0, 0, 0, Default_Handler,
    Default_Handler, 0, Default_Handler, Default_Handler,
    uart_rx_irq, Default_Handler, uart_rx_irq, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler,
};
