# softctl valve-board firmware: `make` builds firmware.hex for the ATmega2560
# with Debian's gcc-avr and avr-libc; `make flash PORT=/dev/ttyACM0` uploads it
# with avrdude (the Arduino MEGA's stk500v2 bootloader); `make sim` builds
# run_firmware, which runs firmware.elf in simavr with USART0 on a pty
# (Debian's libsimavr-dev and libelf-dev).
MCU = atmega2560
F_CPU = 16000000UL
CC = avr-gcc
OBJCOPY = avr-objcopy
SIZE = avr-size
CEILING ?= 65535u
CFLAGS = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DSETPOINT_LIMIT_CEILING=$(CEILING) -Os -std=c99 -Wall -Wextra -Werror
SOURCES = main.c protocol.c
BUILD ?= build

all: $(BUILD)/firmware.hex

$(BUILD)/firmware.elf: $(SOURCES) protocol.h
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ $(SOURCES)
	$(SIZE) $@

$(BUILD)/firmware.hex: $(BUILD)/firmware.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

sim: $(BUILD)/firmware.elf $(BUILD)/run_firmware

$(BUILD)/run_firmware: sim/run_firmware.c
	mkdir -p $(BUILD)
	gcc -O2 -o $@ $< $$(pkg-config --cflags --libs simavr simavrparts) -lelf -lpthread

flash: $(BUILD)/firmware.hex
	avrdude -p $(MCU) -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)

.PHONY: all sim flash clean
