/* STM32F446 start-up: vector table (to TIM7, IRQ 55), .data copy, .bss clear, FPU on. */
#include <stdint.h>

extern uint32_t _data_load, _data_start, _data_end, _bss_start, _bss_end, _stack_top;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void USART2_IRQHandler(void);
void TIM6_DAC_IRQHandler(void);
void TIM7_IRQHandler(void);

void Default_Handler(void) {
    /* an unexpected interrupt: stop the motor output where it is generated, then halt */
    *(volatile uint32_t *)(0x40020400u + 0x18u) = 1u << (16 + 4); /* PB4 low: driver disabled */
    for (;;) {
    }
}

void Reset_Handler(void) {
    uint32_t *src = &_data_load, *dst = &_data_start;
    while (dst < &_data_end)
        *dst++ = *src++;
    for (dst = &_bss_start; dst < &_bss_end;)
        *dst++ = 0;
    *(volatile uint32_t *)0xE000ED88u |= (0xFu << 20); /* CPACR: CP10, CP11 full access */
    __asm volatile("dsb\n isb");
    main();
    for (;;) {
    }
}

#define IRQS 56 /* GNU range designators: arm-none-eabi-gcc */
__attribute__((section(".vectors"), used)) static void (*const vectors[16 + IRQS])(void) = {
    [0] = (void (*)(void))(&_stack_top),
    [1] = Reset_Handler,
    [2 ... 15] = Default_Handler,
    [16 ... 16 + 37] = Default_Handler,
    [16 + 38] = USART2_IRQHandler,
    [16 + 39 ... 16 + 53] = Default_Handler,
    [16 + 54] = TIM6_DAC_IRQHandler,
    [16 + 55] = TIM7_IRQHandler,
};
