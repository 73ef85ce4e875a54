# SATS crane firmware: build the sketch with the Arduino AVR core and avr-gcc alone, check its size,
# flash it, and build the simulated board (simavr) the tests run it on.
#
#   make                          # Uno (ATmega328P): build/uno/sats_crane.{elf,hex} and the size check
#   make BOARD=mega               # Mega 2560
#   make flash PORT=/dev/ttyACM0  # avrdude, as the Arduino IDE uploads (BOARD=mega for the Mega)
#   make sim                      # build/sim_board: the ATmega328P under simavr, UART0 on a pty
#
# Needs (Debian/Ubuntu): apt-get install gcc-avr avr-libc arduino-core-avr
#   make sim:   libsimavr-dev libsimavrparts1 libelf-dev;   make flash: avrdude
# BUILD=DIR puts everything under DIR instead of ./build (for a read-only install).

BOARD ?= uno
ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
BUILD ?= build
OUT := $(BUILD)/$(BOARD)

ifeq ($(BOARD),uno)
  MCU := atmega328p
  VARIANT := standard
  BOARD_DEF := ARDUINO_AVR_UNO
  AVRDUDE_PROGRAMMER := arduino
  RAM_MAX := 1300
else ifeq ($(BOARD),mega)
  MCU := atmega2560
  VARIANT := mega
  BOARD_DEF := ARDUINO_AVR_MEGA2560
  AVRDUDE_PROGRAMMER := wiring
  RAM_MAX := 8192
else
  $(error BOARD must be uno or mega, not '$(BOARD)')
endif
FLASH_MAX := 16384

CC := avr-gcc
CXX := avr-g++
# -DDECIMAL_DIG=17: Debian's arduino-core-avr needs it with Debian's gcc-avr 5.4 (its <float.h> lacks it).
CPPFLAGS := -mmcu=$(MCU) -DF_CPU=16000000L -DARDUINO=10819 -D$(BOARD_DEF) -DARDUINO_ARCH_AVR -DDECIMAL_DIG=17 \
  -I$(ARDUINO_DIR)/cores/arduino -I$(ARDUINO_DIR)/variants/$(VARIANT)
COMMON := -Os -Wall -ffunction-sections -fdata-sections -flto
CFLAGS := $(COMMON) -std=gnu11 -fno-fat-lto-objects
CXXFLAGS := $(COMMON) -std=gnu++11 -fpermissive -fno-exceptions -fno-threadsafe-statics -Wno-error=narrowing
SKETCH := sats_crane
SKETCH_SRC := $(SKETCH)/protocol.cpp $(SKETCH)/pulses.cpp
CORE_DIR := $(ARDUINO_DIR)/cores/arduino
CORE_SRC := $(wildcard $(CORE_DIR)/*.c $(CORE_DIR)/*.cpp $(CORE_DIR)/*.S)
CORE_OBJ := $(patsubst $(CORE_DIR)/%,$(OUT)/core/%.o,$(CORE_SRC))
SKETCH_OBJ := $(OUT)/$(SKETCH).ino.o $(patsubst $(SKETCH)/%,$(OUT)/%.o,$(SKETCH_SRC))

.PHONY: all size flash sim clean
all: $(OUT)/$(SKETCH).hex size

$(OUT)/core/%.c.o: $(CORE_DIR)/%.c
	@mkdir -p $(dir $@)
	$(CC) -c $(CPPFLAGS) $(CFLAGS) $< -o $@
$(OUT)/core/%.cpp.o: $(CORE_DIR)/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) -c $(CPPFLAGS) $(CXXFLAGS) $< -o $@
$(OUT)/core/%.S.o: $(CORE_DIR)/%.S
	@mkdir -p $(dir $@)
	$(CC) -c $(CPPFLAGS) -x assembler-with-cpp -flto $< -o $@
$(OUT)/core.a: $(CORE_OBJ)
	avr-gcc-ar rcs $@ $^

# The .ino is C++ (the IDE adds the Arduino.h include, which the sketch has already).
$(OUT)/$(SKETCH).ino.o: $(SKETCH)/$(SKETCH).ino $(SKETCH)/protocol.h $(SKETCH)/pulses.h
	@mkdir -p $(dir $@)
	$(CXX) -c $(CPPFLAGS) $(CXXFLAGS) -x c++ $< -o $@
$(OUT)/%.cpp.o: $(SKETCH)/%.cpp $(SKETCH)/protocol.h $(SKETCH)/pulses.h
	@mkdir -p $(dir $@)
	$(CXX) -c $(CPPFLAGS) $(CXXFLAGS) $< -o $@

$(OUT)/$(SKETCH).elf: $(SKETCH_OBJ) $(OUT)/core.a
	$(CC) -mmcu=$(MCU) -Os -flto -fuse-linker-plugin -Wl,--gc-sections -o $@ $(SKETCH_OBJ) $(OUT)/core.a -lm
$(OUT)/$(SKETCH).hex: $(OUT)/$(SKETCH).elf
	avr-objcopy -O ihex -R .eeprom $< $@

# Flash = .text + .data (the initial values are stored in flash); static RAM = .data + .bss.
size: $(OUT)/$(SKETCH).elf
	@avr-size -A $< | awk -v board=$(BOARD) -v ram_max=$(RAM_MAX) -v flash_max=$(FLASH_MAX) \
	  '$$1 == ".text" { t = $$2 } $$1 == ".data" { d = $$2 } $$1 == ".bss" { b = $$2 } \
	   END { printf "%s: flash %d B (max %d), static RAM %d B (max %d)\n", board, t + d, flash_max, d + b, ram_max; \
	         if (t + d > flash_max || d + b > ram_max) { print "size check failed" > "/dev/stderr"; exit 1 } }'

PORT ?= /dev/ttyACM0
flash: $(OUT)/$(SKETCH).hex
	avrdude -p $(MCU) -c $(AVRDUDE_PROGRAMMER) -P $(PORT) -b 115200 -D -U flash:w:$<:i

sim: $(BUILD)/sim_board
$(BUILD)/sim_board: sim_board.c
	@mkdir -p $(dir $@)
	cc -O2 -Wall -Wextra -std=gnu11 -I/usr/include/simavr -o $@ $< -lsimavr -lelf -lpthread -lutil

clean:
	rm -rf $(BUILD)
