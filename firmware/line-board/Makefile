# softtrack line-board firmware: plain avr-gcc and avr-libc, no Arduino core.
#
#   make            the firmware (build/line-board.elf and .hex) and its flash and RAM use
#   make test       the protocol core's unit tests, compiled for this machine
#   make sim        the simavr harness and a test build that can be told to hang
#   make flash PORT=/dev/ttyACM0    flash an Uno or a Nano through its bootloader
#
# Debian: apt-get install gcc-avr avr-libc (firmware), simavr libsimavr-dev (sim), avrdude.

MCU ?= atmega328p
F_CPU ?= 16000000UL
BUILD ?= build
PORT ?= /dev/ttyACM0

AVR_CFLAGS = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu11 -Wall -Wextra -Werror \
	-ffunction-sections -fdata-sections
AVR_LDFLAGS = -Wl,--gc-sections
HOST_CFLAGS = -std=c11 -Wall -Wextra -Werror -g -O1 -fsanitize=address,undefined
SIM_CFLAGS = -std=gnu11 -Wall -Wextra -Werror -O2 -I/usr/include/simavr
SIM_LIBS = -lsimavr -lutil

SOURCES = main_avr.c line_core.c
HEADERS = line_core.h line_hw.h pins.h

.PHONY: all test sim flash size clean

all: $(BUILD)/line-board.hex size

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/line-board.elf: $(SOURCES) $(HEADERS) | $(BUILD)
	avr-gcc $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ $(SOURCES)

# The same firmware, plus one line (`HANG`) that stops its main loop: for the chip
# watchdog's test only, never flashed.
$(BUILD)/line-board-hang.elf: $(SOURCES) $(HEADERS) | $(BUILD)
	avr-gcc $(AVR_CFLAGS) -DLINE_BOARD_TEST_HANG $(AVR_LDFLAGS) -o $@ $(SOURCES)

$(BUILD)/line-board.hex: $(BUILD)/line-board.elf
	avr-objcopy -O ihex -R .eeprom $< $@

size: $(BUILD)/line-board.elf
	avr-size --format=avr --mcu=$(MCU) $<

$(BUILD)/test_line_core: test/test_line_core.c line_core.c $(HEADERS) | $(BUILD)
	cc $(HOST_CFLAGS) -I. -o $@ test/test_line_core.c line_core.c

test: $(BUILD)/test_line_core
	$(BUILD)/test_line_core

$(BUILD)/simavr-harness: sim/harness.c pins.h | $(BUILD)
	cc $(SIM_CFLAGS) -I. -o $@ sim/harness.c $(SIM_LIBS)

sim: $(BUILD)/simavr-harness $(BUILD)/line-board.elf $(BUILD)/line-board-hang.elf

flash: $(BUILD)/line-board.hex
	avrdude -p m328p -c arduino -P $(PORT) -b 115200 -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
