/* hal.h for an STM32F446RE on a Nucleo-64 board (NUCLEO-F446RE) driving a cart-pendulum rig.
 * Written against the reference manual RM0390 and compiled in CI; it has NOT run on physical
 * hardware (docs/firmware.md). Pin map:
 *
 *   USART2 TX PA2 / RX PA3 (AF7)  protocol, through the ST-LINK virtual COM port, 2 000 000 bit/s
 *   PC8  input, pull-up           DTR from an external USB-UART (low = host present); optional
 *   TIM2 CH1 PA15 / CH2 PB3 (AF1) cart encoder A/B, encoder mode x4, 32-bit counter
 *   TIM5 CH1 PA0  / CH2 PA1 (AF2) pole encoder A/B, encoder mode x4, 32-bit counter
 *   TIM1 CH1 PA8 (AF1)            motor PWM, 20 kHz, duty = |command| / 32767
 *   PB5  output                   motor direction (high = toward +x)
 *   PB4  output                   motor driver enable (high = enabled; off at reset)
 *   PB10 input, pull-down         driver ready (high = ready); low or a broken wire = DRIVER
 *   PC0 / PC1 input, pull-up      -x / +x end-stop, normally closed to GND: high = pressed
 *   PC2  input, pull-up           e-stop, normally closed to GND: high = active
 *   TIM6                          control tick (update interrupt), 1 MHz time base
 *   TIM7                          free-running 1 MHz device clock, extended to 64 bits
 *
 * Clock: the ST-LINK's 8 MHz MCO as HSE bypass (crystal accuracy, section 2.2 of
 * docs/protocol.md) through the PLL to 168 MHz; APB1 42 MHz (timers 84 MHz), APB2 84 MHz. */
#include <stdbool.h>
#include <stdint.h>

#include "../../core/device.h"
#include "../../hal.h"
#include "regs.h"

#define PWM_ARR 8399u  /* 168 MHz / 8400 = 20 kHz */
#define RX_LEN 256u
#define TX_LEN 512u

static fw_device_t device;
static volatile uint8_t rx_buf[RX_LEN];
static volatile uint16_t rx_head, rx_tail;
static volatile uint8_t tx_buf[TX_LEN];
static volatile uint16_t tx_head, tx_tail;
static volatile uint32_t clock_high;        /* TIM7 overflows */
static volatile bool tick_pending;          /* the tick ISR's mailbox ... */
static volatile uint64_t tick_us;
static volatile int32_t tick_pole, tick_cart;
static volatile uint8_t tick_switches, tick_inputs;
static volatile uint32_t ticks_missed;      /* ... and a tick that found it still full */

static void pin_mode(gpio_t *g, unsigned pin, unsigned mode, unsigned pull, unsigned af) {
    g->MODER = (g->MODER & ~(3u << (2 * pin))) | (mode << (2 * pin));
    g->PUPDR = (g->PUPDR & ~(3u << (2 * pin))) | (pull << (2 * pin));
    g->AFR[pin / 8] = (g->AFR[pin / 8] & ~(0xFu << (4 * (pin % 8)))) | (af << (4 * (pin % 8)));
}
enum { IN = 0, OUT = 1, AF = 2, NOPULL = 0, PULLUP = 1, PULLDOWN = 2 };

static void clock_init(void) {
    RCC_CR |= RCC_CR_HSEBYP | RCC_CR_HSEON;
    while (!(RCC_CR & RCC_CR_HSERDY)) {
    }
    /* PLLM 8, PLLN 336, PLLP /2, PLLQ 7, source HSE: 168 MHz */
    RCC_PLLCFGR = 8u | (336u << 6) | (0u << 16) | (1u << 22) | (7u << 24);
    RCC_CR |= RCC_CR_PLLON;
    while (!(RCC_CR & RCC_CR_PLLRDY)) {
    }
    FLASH_ACR = 5u | (1u << 8) | (1u << 9) | (1u << 10); /* 5 wait states, prefetch, caches */
    RCC_CFGR = (5u << 10) | (4u << 13) | 2u;             /* APB1 /4, APB2 /2, SYSCLK = PLL */
    while (((RCC_CFGR >> 2) & 3u) != 2u) {
    }
}

static void gpio_init(void) {
    RCC_AHB1ENR |= 7u; /* GPIOA, B, C */
    pin_mode(GPIOA, 2, AF, NOPULL, 7);
    pin_mode(GPIOA, 3, AF, PULLUP, 7);
    pin_mode(GPIOA, 15, AF, PULLUP, 1);
    pin_mode(GPIOB, 3, AF, PULLUP, 1);
    pin_mode(GPIOA, 0, AF, PULLUP, 2);
    pin_mode(GPIOA, 1, AF, PULLUP, 2);
    pin_mode(GPIOA, 8, AF, NOPULL, 1);
    GPIOB->BSRR = (1u << (16 + 4)) | (1u << (16 + 5)); /* driver disabled before the pins drive */
    pin_mode(GPIOB, 4, OUT, NOPULL, 0);
    pin_mode(GPIOB, 5, OUT, NOPULL, 0);
    pin_mode(GPIOB, 10, IN, PULLDOWN, 0);
    for (unsigned pin = 0; pin < 3; pin++)
        pin_mode(GPIOC, pin, IN, PULLUP, 0);
    pin_mode(GPIOC, 8, IN, PULLUP, 0);
}

static void encoder_init(tim_t *t) {
    t->SMCR = 3u;                         /* encoder mode 3: count on both edges of both inputs */
    t->CCMR1 = 1u | (1u << 8) | (3u << 4) | (3u << 12); /* CC1S = TI1, CC2S = TI2, filter 3 */
    t->CCER = 0u;
    t->ARR = 0xFFFFFFFFu;                 /* 32 bits: no extension needed */
    t->CNT = 0u;
    t->CR1 = TIM_CR1_CEN;
}

static void timers_init(void) {
    RCC_APB1ENR |= (1u << 0) | (1u << 3) | (1u << 4) | (1u << 5) | (1u << 17); /* TIM2,5,6,7 USART2 */
    RCC_APB2ENR |= 1u;                                                         /* TIM1 */
    encoder_init(TIM2);
    encoder_init(TIM5);
    TIM1->PSC = 0u;
    TIM1->ARR = PWM_ARR;
    TIM1->CCMR1 = (6u << 4) | (1u << 3);  /* PWM mode 1, preload */
    TIM1->CCER = 1u;                      /* CC1 output */
    TIM1->BDTR = 1u << 15;                /* main output enable */
    TIM1->CCR1 = 0u;
    TIM1->CR1 = TIM_CR1_CEN;
    TIM7->PSC = 83u;                      /* 84 MHz / 84 = 1 MHz */
    TIM7->ARR = 0xFFFFu;
    TIM7->EGR = TIM_EGR_UG;
    TIM7->SR = 0u;
    TIM7->DIER = TIM_DIER_UIE;
    TIM7->CR1 = TIM_CR1_CEN;
    TIM6->PSC = 83u;
    NVIC_ISER(IRQ_TIM7 / 32) = 1u << (IRQ_TIM7 % 32);
    NVIC_ISER(IRQ_TIM6_DAC / 32) = 1u << (IRQ_TIM6_DAC % 32);
}

static void usart_init(void) {
    USART2->BRR = (1u << 4) | 5u;         /* 42 MHz / (16 * 1.3125) = 2 000 000 bit/s */
    USART2->CR1 = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    NVIC_ISER(IRQ_USART2 / 32) = 1u << (IRQ_USART2 % 32);
}

uint64_t hal_now_us(void) {
    uint32_t high, low, again;
    bool overflow;
    do { /* consistent reads of the ISR's count and the counter */
        high = clock_high;
        low = TIM7->CNT;
        overflow = (TIM7->SR & TIM_SR_UIF) != 0;
        again = clock_high;
    } while (high != again);
    if (overflow && low < 0x8000u)
        high++; /* wrapped, its interrupt not yet taken (called with interrupts masked) */
    return ((uint64_t)high << 16) | low;
}

void TIM7_IRQHandler(void);
void TIM7_IRQHandler(void) {
    TIM7->SR = 0u;
    clock_high++;
}

static uint8_t read_switches(void) {
    uint32_t c = GPIOC->IDR;
    return (uint8_t)(c & 7u); /* PC0 -x, PC1 +x, PC2 e-stop: high = pressed (section 8.3) */
}

static uint8_t read_inputs(void) {
    return (GPIOB->IDR & (1u << 10)) ? (uint8_t)0 : (uint8_t)IN_DRIVER_FAULT; /* not ready */
}

/* The control tick: both encoders latched back to back (within a few bus cycles), the time
 * and the inputs; the main loop runs the core on them (never re-entered from here). */
void TIM6_DAC_IRQHandler(void);
void TIM6_DAC_IRQHandler(void) {
    TIM6->SR = 0u;
    int32_t cart = (int32_t)TIM2->CNT;
    int32_t pole = (int32_t)TIM5->CNT;
    uint64_t t = hal_now_us();
    if (tick_pending) {
        ticks_missed++;
        return;
    }
    tick_us = t;
    tick_pole = pole;
    tick_cart = cart;
    tick_switches = read_switches();
    tick_inputs = read_inputs();
    tick_pending = true;
}

void hal_tick(uint64_t first_tick_us, uint32_t period_us) {
    (void)first_tick_us; /* the timer starts now: its first update is one period later */
    TIM6->CR1 = 0u;
    if (period_us == 0)
        return;
    TIM6->ARR = period_us - 1u;
    TIM6->CNT = 0u;
    TIM6->EGR = TIM_EGR_UG;
    TIM6->SR = 0u;
    TIM6->DIER = TIM_DIER_UIE;
    TIM6->CR1 = TIM_CR1_CEN;
}

void hal_motor(int16_t command) {
    int32_t mag = command < 0 ? -(int32_t)command : command;
    if (command > 0)
        GPIOB->BSRR = 1u << 5;
    else
        GPIOB->BSRR = 1u << (16 + 5);
    TIM1->CCR1 = (uint32_t)mag * PWM_ARR / 32767u;
    GPIOB->BSRR = command ? (1u << 4) : (1u << (16 + 4));
}

void USART2_IRQHandler(void);
void USART2_IRQHandler(void) {
    uint32_t sr = USART2->SR;
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {
        uint8_t b = (uint8_t)USART2->DR;
        uint16_t next = (uint16_t)((rx_head + 1u) % RX_LEN);
        if (next != rx_tail) { /* a full buffer drops the byte: the frame fails its CRC */
            rx_buf[rx_head] = b;
            rx_head = next;
        }
    }
    if ((sr & USART_SR_TXE) && (USART2->CR1 & USART_CR1_TXEIE)) {
        if (tx_tail == tx_head) {
            USART2->CR1 &= ~USART_CR1_TXEIE;
        } else {
            USART2->DR = tx_buf[tx_tail];
            tx_tail = (uint16_t)((tx_tail + 1u) % TX_LEN);
        }
    }
}

void hal_uart_write(const uint8_t *data, size_t n, int droppable) {
    size_t room = (tx_tail + TX_LEN - tx_head - 1u) % TX_LEN;
    if (n > room && droppable)
        return; /* section 8.5: drop a report rather than delay the tick */
    for (size_t i = 0; i < n; i++) {
        uint16_t next = (uint16_t)((tx_head + 1u) % TX_LEN);
        while (next == tx_tail) { /* an answer waits for room: the ISR drains it */
        }
        tx_buf[tx_head] = data[i];
        tx_head = next;
        USART2->CR1 |= USART_CR1_TXEIE;
    }
}

void hal_status(uint8_t state, uint16_t faults, uint16_t rx_errors, uint8_t why) {
    (void)state; (void)faults; (void)rx_errors; (void)why; /* no status LED on this port */
}

static uint32_t device_id_from_uid(void) {
    uint32_t h = 2166136261u; /* FNV-1a over the 12 bytes of the unique id */
    for (uint32_t i = 0; i < 12u; i++) {
        h ^= *(volatile uint8_t *)(UID_BASE + i);
        h *= 16777619u;
    }
    return h;
}

int main(void) {
    clock_init();
    gpio_init();
    timers_init();
    usart_init();
    fw_identity_t id = {device_id_from_uid(), 0xF1A70002u, 4096u, 2048u, 26214u};
    fw_init(&device, &id);
    bool host_present = !(GPIOC->IDR & (1u << 8));
    uint64_t last_clock = 0;
    for (;;) {
        while (rx_tail != rx_head) {
            uint8_t b = rx_buf[rx_tail];
            rx_tail = (uint16_t)((rx_tail + 1u) % RX_LEN);
            fw_rx_bytes(&device, &b, 1);
        }
        if (tick_pending) {
            fw_sample(&device, tick_us, tick_pole, tick_cart, tick_switches, tick_inputs, true);
            tick_pending = false;
        }
        uint64_t now = hal_now_us();
        if (now - last_clock >= 10000u) { /* the input faults in every state (section 8.2) */
            last_clock = now;
            fw_sample(&device, now, 0, 0, read_switches(), read_inputs(), false);
        }
        bool present = !(GPIOC->IDR & (1u << 8));
        if (host_present && !present)
            fw_port_closed(&device); /* DTR dropped (section 2.1) */
        host_present = present;
    }
}
