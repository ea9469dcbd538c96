# The firmware: the portable core (core/), the simulated board's HAL (sim/), the host build
# (host/), the Cortex-M4 image for QEMU's mps2-an386 (arm/) and the STM32F446 Nucleo port
# (boards/nucleo_f446re/). `make -C firmware` builds them into firmware/build/.
CC ?= cc
ARM_CC := arm-none-eabi-gcc
ARM_SIZE := arm-none-eabi-size
B := build
CFLAGS_COMMON := -std=c11 -O2 -Wall -Wextra -Werror -Wconversion -Wno-sign-conversion -Wshadow
CORE := core/proto.c core/stops.c core/device.c
ARM_FLAGS := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -ffunction-sections \
  -fdata-sections -nostartfiles --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections

.PHONY: all host arm board clean
all: host arm board

host: $(B)/firmware-host $(B)/fw-vectors

$(B)/firmware-host: $(CORE) sim/bridge.c host/main.c core/*.h sim/bridge.h hal.h | $(B)
	$(CC) $(CFLAGS_COMMON) -o $@ $(CORE) sim/bridge.c host/main.c -lm

$(B)/fw-vectors: $(CORE) host/vectors.c core/*.h hal.h | $(B)
	$(CC) $(CFLAGS_COMMON) -o $@ $(CORE) host/vectors.c -lm

arm: $(B)/firmware-qemu.elf

$(B)/firmware-qemu.elf: $(CORE) sim/bridge.c arm/*.c arm/*.ld core/*.h hal.h | $(B)
	$(ARM_CC) $(CFLAGS_COMMON) -Os $(ARM_FLAGS) -T arm/mps2_an386.ld -o $@ $(CORE) sim/bridge.c \
	  arm/startup.c arm/main.c -lm
	$(ARM_SIZE) $@ | tee $(B)/firmware-qemu.size

board: $(B)/nucleo_f446re.elf $(B)/nucleo_f446re.bin

$(B)/nucleo_f446re.bin: $(B)/nucleo_f446re.elf
	arm-none-eabi-objcopy -O binary $< $@

$(B)/nucleo_f446re.elf: $(CORE) boards/nucleo_f446re/*.c boards/nucleo_f446re/*.h boards/nucleo_f446re/*.ld | $(B)
	$(ARM_CC) $(CFLAGS_COMMON) -Os $(ARM_FLAGS) -T boards/nucleo_f446re/stm32f446re.ld -o $@ \
	  $(CORE) boards/nucleo_f446re/*.c -lm
	$(ARM_SIZE) $@ | tee $(B)/nucleo_f446re.size

$(B):
	mkdir -p $@

clean:
	rm -rf $(B)
