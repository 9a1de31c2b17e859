/*
 * The board's pin map and serial speed: the one place to change them.
 *
 * Pumps are driven by the PWM outputs of Timer1 and Timer2 (Timer0 keeps the ms clock), so
 * their pins are fixed by the chip:
 *   pump 0: OC1A, PB1, Arduino D9     (Timer1: 16 kHz, 1000 steps)
 *   pump 1: OC1B, PB2, Arduino D10
 *   pump 2: OC2A, PB3, Arduino D11    (Timer2: phase correct, 31.4 kHz, 255 steps)
 *   pump 3: OC2B, PD3, Arduino D3
 * each through a logic-level MOSFET or a motor driver. Valves are plain outputs, one per
 * valve, through a driver; wire them so that an unpowered valve vents (VALVE_VENT_LEVEL 0).
 * D13 is not a valve: the Uno's bootloader blinks it.
 *
 * Analog channel i is ADCi, Arduino Ai (A0 to A3), read against AVcc: an angle sensor wired
 * as a divider between 5 V and GND, its wiper on the pin. A4 and A5 stay free for I2C.
 */
#ifndef PINS_H
#define PINS_H

#define BOARD_BAUD 115200UL

#define PUMPS 4
#define VALVES 4
#define ADCS 4

/* Valve i on bit VALVE<i>_BIT of port VALVE<i>_PORT (PORTB, PORTC or PORTD). */
#define VALVE0_PORT D
#define VALVE0_BIT 7 /* Arduino D7 */
#define VALVE1_PORT B
#define VALVE1_BIT 0 /* Arduino D8 */
#define VALVE2_PORT B
#define VALVE2_BIT 4 /* Arduino D12 */
#define VALVE3_PORT D
#define VALVE3_BIT 4 /* Arduino D4 */

/* The level of a valve pin that vents: 0 for a valve that vents unpowered. */
#define VALVE_VENT_LEVEL 0

/* Timer1 counts 0..PWM_TOP at 16 MHz without prescaling: 16 kHz, above hearing, and 1000
 * steps, so a duty in tenths of a percent maps to the compare register one to one. */
#define PWM_TOP 999

#endif
