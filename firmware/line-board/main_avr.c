/*
 * softtrack line-protocol firmware for an ATmega328P at 16 MHz (Arduino Uno, Nano): the
 * chip side of line_hw.h (four pumps, four valves, four analog channels), a 1 ms clock, the
 * UART, and two watchdogs.
 *
 * - Every output is driven to its safe level by the first instructions after reset
 *   (vent_at_reset, in .init3, before the C runtime has even cleared memory): whatever
 *   reset the chip, it comes up vented.
 * - The protocol's own watchdog (line_core.c) vents when the host goes quiet.
 * - The chip's watchdog timer is the second line: the main loop resets it on each pass, so
 *   a loop that hangs resets the chip within WDT_TIMEOUT, and the chip boots vented and says
 *   `VENTED chip-watchdog` before its HELLO.
 *
 * Build: `make` (avr-gcc and avr-libc; no Arduino core). It also builds as the Arduino
 * sketch line-board.ino, whose own main() this is.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <stdint.h>

#include "line_core.h"
#include "line_hw.h"
#include "pins.h"

#define CAT(a, b) a##b
#define PORT_OF(x) CAT(PORT, x)
#define DDR_OF(x) CAT(DDR, x)

/* MCUSR as the chip left it, read before it is cleared. Not zeroed by the C runtime. */
static uint8_t reset_cause __attribute__((section(".noinit")));

static void valve_level(uint8_t valve, uint8_t high)
{
#define SET(p, b) (high ? (PORT_OF(p) |= _BV(b)) : (PORT_OF(p) &= (uint8_t)~_BV(b)))
    switch (valve) {
    case 0: SET(VALVE0_PORT, VALVE0_BIT); break;
#if VALVES > 1
    case 1: SET(VALVE1_PORT, VALVE1_BIT); break;
#endif
#if VALVES > 2
    case 2: SET(VALVE2_PORT, VALVE2_BIT); break;
#endif
#if VALVES > 3
    case 3: SET(VALVE3_PORT, VALVE3_BIT); break;
#endif
    }
#undef SET
}

/* The first code after reset. After a watchdog reset the watchdog stays enabled at its
 * shortest timeout (16 ms), so it is cleared here, WDRF first, as the datasheet requires;
 * then every pump pin low and every valve at its vent level, each written to the port
 * before it becomes an output, so no pin glitches. */
void vent_at_reset(void) __attribute__((naked, used, section(".init3")));
void vent_at_reset(void)
{
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
    PORTB &= (uint8_t)~(_BV(PB1) | _BV(PB2) | _BV(PB3));
    PORTD &= (uint8_t)~_BV(PD3);
    DDRB |= _BV(DDB1) | _BV(DDB2) | _BV(DDB3);
    DDRD |= _BV(DDD3);
    valve_level(0, VALVE_VENT_LEVEL);
    DDR_OF(VALVE0_PORT) |= _BV(VALVE0_BIT);
#if VALVES > 1
    valve_level(1, VALVE_VENT_LEVEL);
    DDR_OF(VALVE1_PORT) |= _BV(VALVE1_BIT);
#endif
#if VALVES > 2
    valve_level(2, VALVE_VENT_LEVEL);
    DDR_OF(VALVE2_PORT) |= _BV(VALVE2_BIT);
#endif
#if VALVES > 3
    valve_level(3, VALVE_VENT_LEVEL);
    DDR_OF(VALVE3_PORT) |= _BV(VALVE3_BIT);
#endif
}

/* ---- line_hw.h on the chip ---------------------------------------------------------- */

void hw_pump(uint8_t pump, uint16_t tenths)
{
    /* In fast PWM (Timer1) a compare value of 0 still gives a one-clock spike each period
     * (the datasheet's "narrow spike"), so 0 disconnects the pin from the timer and holds it
     * low; otherwise the pulse is (OCR1x + 1) / (TOP + 1) of the period. In phase-correct
     * PWM (Timer2) the pin is high for OCR2x / 255 of the period; 0 disconnects it too, so
     * that an off pump is a pin held low on both timers. */
    if (pump < 2) {
        volatile uint16_t *ocr = pump == 0 ? &OCR1A : &OCR1B;
        uint8_t com = pump == 0 ? _BV(COM1A1) : _BV(COM1B1);
        uint8_t pin = pump == 0 ? _BV(PB1) : _BV(PB2);
        if (tenths) {
            *ocr = tenths - 1;
            TCCR1A |= com;
        } else {
            TCCR1A &= (uint8_t)~com;
            PORTB &= (uint8_t)~pin;
        }
    } else if (pump < 4) {
        volatile uint8_t *ocr = pump == 2 ? &OCR2A : &OCR2B;
        uint8_t com = pump == 2 ? _BV(COM2A1) : _BV(COM2B1);
        /* Rounded to the nearest of the 255 steps; any duty above 0 keeps at least one. */
        uint8_t steps = (uint8_t)(((uint32_t)tenths * 255 + 500) / 1000);
        if (tenths) {
            *ocr = steps ? steps : 1;
            TCCR2A |= com;
        } else {
            TCCR2A &= (uint8_t)~com;
            if (pump == 2)
                PORTB &= (uint8_t)~_BV(PB3);
            else
                PORTD &= (uint8_t)~_BV(PD3);
        }
    }
}

/* The newest conversion of each channel, from adc_poll. */
static uint16_t adc_value[ADCS];
static uint8_t adc_channel;

uint16_t hw_adc(uint8_t channel)
{
    return channel < ADCS ? adc_value[channel] : 0;
}

/* One channel after the other, without waiting: a finished conversion is stored and the next
 * channel's started. Called every pass of the main loop, which the 1 ms tick wakes at least;
 * a conversion takes 13 ADC clocks at 125 kHz, 104 us, so each channel is at most
 * ADCS ms old. */
static void adc_poll(void)
{
    if (ADCSRA & _BV(ADSC))
        return;
    if (ADCSRA & _BV(ADIF)) {
        adc_value[adc_channel] = ADC; /* ADCL then ADCH, as the datasheet requires */
        ADCSRA |= _BV(ADIF);          /* cleared by writing a one */
        adc_channel = (uint8_t)((adc_channel + 1) % ADCS);
    }
    /* The multiplexer is changed only while no conversion runs. */
    ADMUX = (uint8_t)(_BV(REFS0) | adc_channel);
    ADCSRA |= _BV(ADSC);
}

void hw_valve(uint8_t valve, uint8_t vent)
{
    valve_level(valve, vent ? VALVE_VENT_LEVEL : !VALVE_VENT_LEVEL);
}

void hw_send(const char *bytes, uint8_t len)
{
    /* Blocking: a reply is at most ~60 bytes, 5 ms at 115200 baud, while received bytes
     * keep arriving in the ring below. */
    for (uint8_t i = 0; i < len; i++) {
        while (!(UCSR0A & _BV(UDRE0)))
            ;
        UDR0 = (uint8_t)bytes[i];
    }
}

/* ---- time and the UART ---------------------------------------------------------------- */

static volatile uint32_t now_ms;

ISR(TIMER0_COMPA_vect)
{
    now_ms++;
}

static uint32_t millis(void)
{
    uint8_t s = SREG;
    cli();
    uint32_t t = now_ms;
    SREG = s;
    return t;
}

/* Received bytes, from the RX interrupt to the main loop. 256 bytes: a whole cycle's lines
 * (about 130 bytes at four pumps and four valves) with room for the ~40 that arrive while a
 * reply (ACK and ADC) is sent. */
#define RING 256
static volatile uint8_t ring[RING];
static volatile uint8_t head, tail; /* uint8_t: RING is 256, so they wrap by themselves */

ISR(USART_RX_vect)
{
    uint8_t byte = UDR0;
    uint8_t next = (uint8_t)((head + 1) % RING);
    /* A full ring drops the byte; the line it was in then fails its checksum. */
    if (next != tail) {
        ring[head] = byte;
        head = next;
    }
}

static void start_hardware(void)
{
    /* Timer0: CTC at 1 kHz (16 MHz / 64 / 250), the ms clock. */
    TCCR0A = _BV(WGM01);
    TCCR0B = _BV(CS01) | _BV(CS00);
    OCR0A = 249;
    TIMSK0 = _BV(OCIE0A);
    /* Timer1: fast PWM with ICR1 as TOP (mode 14), no prescaler; outputs connected only
     * while their duty is above 0 (hw_pump). */
    ICR1 = PWM_TOP;
    TCCR1A = _BV(WGM11);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS10);
    /* Timer2: phase-correct PWM with TOP 0xFF (mode 1), no prescaler: 16 MHz / 510. */
    TCCR2A = _BV(WGM20);
    TCCR2B = _BV(CS20);
    /* ADC: AVcc reference, prescaler 128 (125 kHz, inside the 50 to 200 kHz the datasheet
     * asks for full resolution), the analog pins' digital input buffers off. */
    ADMUX = _BV(REFS0);
    ADCSRA = _BV(ADEN) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);
    DIDR0 = (uint8_t)((1u << ADCS) - 1);
    /* UART: 8N1, double speed, receive interrupt. */
    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)((F_CPU + 4 * BOARD_BAUD) / (8 * BOARD_BAUD) - 1);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

#ifdef LINE_BOARD_TEST_HANG
/* Test builds only: the line `HANG` makes the main loop stop, as a bug would. */
static uint8_t hang_requested(uint8_t byte)
{
    static const char want[] = "HANG*00\n";
    static uint8_t at;
    at = byte == (uint8_t)want[at] ? at + 1 : byte == (uint8_t)want[0];
    return want[at] == 0;
}
#endif

int main(void)
{
    static struct line_board board;
    start_hardware();
    wdt_enable(WDTO_60MS);
    sei();
    const char *why = (reset_cause & _BV(WDRF)) ? "chip-watchdog" : (reset_cause & _BV(BORF)) ? "brown-out" : 0;
    reset_cause = 0;
    line_start(&board, PUMPS, VALVES, ADCS, millis(), why);
    set_sleep_mode(SLEEP_MODE_IDLE);
    for (;;) {
        wdt_reset();
        while (tail != head) {
            uint8_t byte = ring[tail];
            tail = (uint8_t)((tail + 1) % RING);
#ifdef LINE_BOARD_TEST_HANG
            if (hang_requested(byte))
                for (;;)
                    ;
#endif
            line_byte(&board, byte, millis());
        }
        line_tick(&board, millis());
        adc_poll();
        /* Idle until the next byte or ms tick; the timers and the UART run on. Interrupts
         * are enabled by the sei() just before sleep, which cannot be interrupted, so a
         * byte that arrives between the check and the sleep still wakes the loop. */
        cli();
        if (tail == head) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
