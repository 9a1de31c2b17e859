/*
 * The softtrack line protocol, board side, in portable C: no registers, no interrupts, no
 * clock of its own. The firmware feeds it every byte the host sends and the time in ms; it
 * drives the outputs and answers through the three functions of line_hw.h. The same code is
 * compiled for the host and unit-tested there (test/test_line_core.c).
 *
 * Lines are ASCII, ended by '\n', each ending in '*' and the XOR of every byte before it as
 * two upper-case hex digits. A line whose checksum fails, that is too long, not ASCII, or not
 * one of the messages below is ignored: it does not even count as heard.
 *
 *   host to board                 board to host
 *   PWM <pump> <percent>          HELLO softtrack-line 2 pumps=<n> valves=<n> adc=<n>
 *   VALVE <valve> HOLD|VENT       ACK <seq>
 *   SAFE                          ADC <v0> <v1> ...   (after each ACK, with adc > 0)
 *   HB <seq>                      VENTED <reason>
 *   WDT <ms>                      ERR <text>
 *
 * ADC carries the newest raw reading of each analog channel, 0 to 1023, channel 0 first: the
 * angle sensors (potentiometers, bend sensors) the host turns into joint angles.
 */
#ifndef LINE_CORE_H
#define LINE_CORE_H

#include <stdint.h>

#define LINE_VERSION 2
/* The longest line accepted, checksum included (the host's codec has the same limit). */
#define LINE_MAX 96
#define LINE_WDT_DEFAULT_MS 200
#define LINE_WDT_MIN_MS 20
#define LINE_WDT_MAX_MS 5000
#define LINE_MAX_PUMPS 8
#define LINE_MAX_VALVES 8
#define LINE_MAX_ADC 8

struct line_board {
    uint8_t pumps, valves, adcs;
    /* Pump duty in tenths of a percent, 0..1000; valve state, 1 = vented. */
    uint16_t duty[LINE_MAX_PUMPS];
    uint8_t vented[LINE_MAX_VALVES];
    uint16_t watchdog_ms;
    /* When the last valid line ended. */
    uint32_t last_heard_ms;
    char buf[LINE_MAX + 1];
    uint8_t len;
    /* The line being received is too long or not ASCII: it is dropped at its newline. */
    uint8_t spoiled;
    /* Lines ignored, and watchdog trips, since power-up. */
    uint32_t ignored, trips;
};

/* Power-up: every output safe, the watchdog at its default, then `VENTED <why>` if `why`
 * is not NULL (the chip reset itself), and HELLO. `adcs` analog channels are reported. */
void line_start(struct line_board *b, uint8_t pumps, uint8_t valves, uint8_t adcs, uint32_t now_ms,
                const char *why);

/* One byte from the host, at `now_ms`. */
void line_byte(struct line_board *b, uint8_t byte, uint32_t now_ms);

/* Call often (every ms): past the watchdog time without a valid line, every pump goes to 0
 * and every valve vents, and the board says `VENTED watchdog` (once: a board already safe
 * has nothing to vent). */
void line_tick(struct line_board *b, uint32_t now_ms);

/* Whether every pump is at 0 and every valve vented. */
int line_is_safe(const struct line_board *b);

#endif
