/* The few STM32F446 registers this port uses, from the reference manual RM0390 (CMSIS headers
 * are not packaged in Debian): base addresses, offsets and the bits named where they are set. */
#ifndef NUCLEO_REGS_H
#define NUCLEO_REGS_H

#include <stdint.h>

#define REG(addr) (*(volatile uint32_t *)(addr))

/* RCC (RM0390 section 6.3) */
#define RCC_BASE 0x40023800u
#define RCC_CR REG(RCC_BASE + 0x00u)
#define RCC_PLLCFGR REG(RCC_BASE + 0x04u)
#define RCC_CFGR REG(RCC_BASE + 0x08u)
#define RCC_AHB1ENR REG(RCC_BASE + 0x30u)
#define RCC_APB1ENR REG(RCC_BASE + 0x40u)
#define RCC_APB2ENR REG(RCC_BASE + 0x44u)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_HSEBYP (1u << 18)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define FLASH_ACR REG(0x40023C00u)

/* GPIO (section 7.4) */
typedef struct {
    volatile uint32_t MODER, OTYPER, OSPEEDR, PUPDR, IDR, ODR, BSRR, LCKR, AFR[2];
} gpio_t;
#define GPIOA ((gpio_t *)0x40020000u)
#define GPIOB ((gpio_t *)0x40020400u)
#define GPIOC ((gpio_t *)0x40020800u)

/* General-purpose and advanced timers (sections 12-17): the common layout */
typedef struct {
    volatile uint32_t CR1, CR2, SMCR, DIER, SR, EGR, CCMR1, CCMR2, CCER, CNT, PSC, ARR, RCR,
        CCR1, CCR2, CCR3, CCR4, BDTR;
} tim_t;
#define TIM1 ((tim_t *)0x40010000u)
#define TIM2 ((tim_t *)0x40000000u)
#define TIM5 ((tim_t *)0x40000C00u)
#define TIM6 ((tim_t *)0x40001000u)
#define TIM7 ((tim_t *)0x40001400u)
#define TIM_CR1_CEN 1u
#define TIM_DIER_UIE 1u
#define TIM_SR_UIF 1u
#define TIM_EGR_UG 1u

/* USART (section 25.6) */
typedef struct {
    volatile uint32_t SR, DR, BRR, CR1, CR2, CR3, GTPR;
} usart_t;
#define USART2 ((usart_t *)0x40004400u)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_SR_ORE (1u << 3)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE (1u << 7)
#define USART_CR1_UE (1u << 13)

/* Cortex-M4 core */
#define NVIC_ISER(n) REG(0xE000E100u + 4u * (n))
#define SCB_CPACR REG(0xE000ED88u)
#define UID_BASE 0x1FFF7A10u /* 96-bit unique device id */

/* Interrupt numbers (table 38) */
#define IRQ_USART2 38u
#define IRQ_TIM6_DAC 54u
#define IRQ_TIM7 55u

#endif
