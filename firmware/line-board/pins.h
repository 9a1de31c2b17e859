/*
 * The board's pin map and serial speed: the one place to change them.
 *
 * Pumps are driven by Timer1's two PWM outputs, so their pins are fixed by the chip:
 *   pump 0: OC1A, PB1, Arduino D9
 *   pump 1: OC1B, PB2, Arduino D10
 * each through a logic-level MOSFET or a motor driver. Valves are plain outputs, one per
 * valve, through a driver; wire them so that an unpowered valve vents (VALVE_VENT_LEVEL 0).
 */
#ifndef PINS_H
#define PINS_H

#define BOARD_BAUD 115200UL

#define PUMPS 2
#define VALVES 2

/* Valve i on bit VALVE<i>_BIT of port VALVE<i>_PORT (PORTB, PORTC or PORTD). */
#define VALVE0_PORT D
#define VALVE0_BIT 7 /* Arduino D7 */
#define VALVE1_PORT B
#define VALVE1_BIT 0 /* Arduino D8 */

/* The level of a valve pin that vents: 0 for a valve that vents unpowered. */
#define VALVE_VENT_LEVEL 0

/* Timer1 counts 0..PWM_TOP at 16 MHz without prescaling: 16 kHz, above hearing, and 1000
 * steps, so a duty in tenths of a percent maps to the compare register one to one. */
#define PWM_TOP 999

#endif
