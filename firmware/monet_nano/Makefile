# Build the Nano sketch with Debian's arduino-mk and arduino-core-avr (`make firmware` from the
# repository root). The build goes to ../../build/firmware, outside the source tree.
BOARD_TAG = nano
# atmega328: the current (Optiboot) bootloader; atmega328old for a Nano with the old one.
BOARD_SUB ?= atmega328
ARDUINO_DIR = /usr/share/arduino
ARDMK_DIR = /usr/share/arduino
AVR_TOOLS_DIR = /usr
AVRDUDE_CONF = /etc/avrdude.conf
ARDUINO_LIBS =
TARGET = monet_nano
OBJDIR = $(abspath ../../build/firmware)
# Debian's avr-libc with arduino-core-avr's C++ headers needs DECIMAL_DIG to build the core.
CXXFLAGS += -DDECIMAL_DIG=17
CFLAGS += -Wall -Wextra
MONITOR_PORT ?= $(PORT)
include /usr/share/arduino/Arduino.mk
