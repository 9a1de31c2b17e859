/*
 * What the protocol core needs of the hardware. The firmware implements these on the chip
 * (main_avr.c); the unit tests implement them in memory.
 */
#ifndef LINE_HW_H
#define LINE_HW_H

#include <stdint.h>

/* Set pump `pump` to `tenths` tenths of a percent of full duty (0..1000); 0 must be off. */
void hw_pump(uint8_t pump, uint16_t tenths);

/* Vent valve `valve` (open it to the atmosphere) or, with `vent` 0, close it to hold. */
void hw_valve(uint8_t valve, uint8_t vent);

/* The newest reading of analog channel `channel`, 0 to 1023. */
uint16_t hw_adc(uint8_t channel);

/* Send `len` bytes to the host: one whole line, its '\n' included. */
void hw_send(const char *bytes, uint8_t len);

#endif
