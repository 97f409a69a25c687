# softctl valve-board firmware: `make` builds firmware.hex for the ATmega2560
# with Debian's gcc-avr and avr-libc; `make flash PORT=/dev/ttyACM0` uploads it
# with avrdude (the Arduino MEGA's stk500v2 bootloader).
MCU = atmega2560
F_CPU = 16000000UL
CC = avr-gcc
OBJCOPY = avr-objcopy
SIZE = avr-size
CFLAGS = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=c99 -Wall -Wextra -Werror
SOURCES = main.c protocol.c
BUILD ?= build

all: $(BUILD)/firmware.hex

$(BUILD)/firmware.elf: $(SOURCES) protocol.h
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ $(SOURCES)
	$(SIZE) $@

$(BUILD)/firmware.hex: $(BUILD)/firmware.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

flash: $(BUILD)/firmware.hex
	avrdude -p $(MCU) -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)

.PHONY: all flash clean
