/*
 * Runs the line-board firmware on a simulated ATmega328P (libsimavr) held to the wall clock,
 * its UART bridged to a pseudo-terminal that softtrack opens as the board's port. It prints,
 * one line each, on stdout:
 *
 *   pty <path>                                the port to open
 *   boot t_us=<t> vented_after_cycles=<n>     every output at its safe level, n cycles after reset
 *   out t_us=<t> pumps=<tenths>,.. valves=<vent|hold|float>,..   whenever an output changes
 *   adc t_us=<t> channel=<i> mv=<mV>          a voltage was put on an analog pin
 *   rx t_us=<t>                               a '\n' reached the UART: a line ended
 *   tx t_us=<t> <line>                        the board sent a line
 *   reset t_us=<t> mcusr=<hex>                the chip reset (the watchdog, if mcusr has 0x08)
 *   lag t_us=<t> behind_ms=<ms>               the simulation fell behind the wall clock
 *
 * The bridge is a wire, not a pipe: a byte crosses it intact only when the baud the host set
 * on its end of the terminal is within 5 % of the one the firmware set in its UART (UBRR0,
 * U2X0); otherwise it arrives as garbage, as it would at the wrong speed on a real cable.
 *
 * Times are simulated microseconds since the start. Outputs are read from the chip's
 * registers as the datasheet defines them (Timer1's compare outputs and registers, the port
 * and direction registers), not from anything the firmware reports.
 *
 * It reads lines from stdin while it runs: `adc <channel> <millivolts>` puts that voltage on
 * analog pin ADC<channel> (AVcc is 5000 mV). simavr converts it as (mV * 1023) / AVcc, where
 * the datasheet has (V * 1024) / Vref: at most one count apart.
 *
 * usage: simavr-harness FIRMWARE.elf [SECONDS]   (stops after SECONDS of simulated time, 600)
 */
#include <fcntl.h>
#include <pty.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>

#include "pins.h"

/* ATmega328P data-space addresses (datasheet, register summary). */
enum {
    PORTB_ = 0x25, DDRB_ = 0x24, PORTC_ = 0x28, PORTD_ = 0x2B, MCUSR_ = 0x54,
    TCCR1A_ = 0x80, ICR1L_ = 0x86, OCR1AL_ = 0x88, OCR1BL_ = 0x8A,
    TCCR2A_ = 0xB0, OCR2A_ = 0xB3, OCR2B_ = 0xB4,
    UCSR0A_ = 0xC0, UBRR0L_ = 0xC4,
};
#define STR_(x) #x
#define STR(x) STR_(x)

static avr_t *avr;
static const char valve_port[VALVES] = {
    STR(VALVE0_PORT)[0],
#if VALVES > 1
    STR(VALVE1_PORT)[0],
#endif
#if VALVES > 2
    STR(VALVE2_PORT)[0],
#endif
#if VALVES > 3
    STR(VALVE3_PORT)[0],
#endif
};
static const uint8_t valve_bit[VALVES] = {
    VALVE0_BIT,
#if VALVES > 1
    VALVE1_BIT,
#endif
#if VALVES > 2
    VALVE2_BIT,
#endif
#if VALVES > 3
    VALVE3_BIT,
#endif
};

static uint64_t t_us(void)
{
    return avr->cycle * 1000000ull / avr->frequency;
}

static uint16_t reg16(uint16_t low)
{
    return (uint16_t)(avr->data[low] | avr->data[low + 1] << 8);
}

static uint16_t port_addr(char port)
{
    return port == 'B' ? PORTB_ : port == 'C' ? PORTC_ : PORTD_;
}

/* A pump's duty in tenths of a percent, as its pin carries it: pumps 0 and 1 on Timer1's
 * fast PWM (OC1A on PB1, OC1B on PB2, TOP in ICR1), pumps 2 and 3 on Timer2's
 * phase-correct PWM (OC2A on PB3, OC2B on PD3, TOP 0xFF, high for OCR2x / 255). */
static int pump_tenths(int pump)
{
    static const uint8_t com[] = {0x80, 0x20, 0x80, 0x20}; /* COMnA1, COMnB1: non-inverting */
    static const uint8_t bit[] = {1, 2, 3, 3};             /* PB1, PB2, PB3, PD3 */
    uint16_t port = pump == 3 ? PORTD_ : PORTB_;
    if (!(avr->data[port - 1] & (1 << bit[pump])))
        return -1; /* not an output: floating */
    if (pump < 2 && (avr->data[TCCR1A_] & com[pump])) {
        uint32_t ocr = reg16(pump == 0 ? OCR1AL_ : OCR1BL_), top = reg16(ICR1L_);
        return ocr >= top ? 1000 : (int)((ocr + 1) * 1000 / (top + 1));
    }
    if (pump >= 2 && (avr->data[TCCR2A_] & com[pump])) {
        uint32_t ocr = avr->data[pump == 2 ? OCR2A_ : OCR2B_];
        return (int)((ocr * 1000 + 127) / 255);
    }
    return (avr->data[port] & (1 << bit[pump])) ? 1000 : 0;
}

/* 'v' vented, 'h' holding, 'f' floating (not an output). */
static char valve_state(int valve)
{
    uint16_t port = port_addr(valve_port[valve]);
    uint8_t mask = (uint8_t)(1 << valve_bit[valve]);
    if (!(avr->data[port - 1] & mask))
        return 'f';
    int level = (avr->data[port] & mask) != 0;
    return level == VALVE_VENT_LEVEL ? 'v' : 'h';
}

static void describe(char *out, size_t len)
{
    size_t n = (size_t)snprintf(out, len, "pumps=");
    for (int p = 0; p < PUMPS; p++)
        n += (size_t)snprintf(out + n, len - n, "%s%d", p ? "," : "", pump_tenths(p));
    n += (size_t)snprintf(out + n, len - n, " valves=");
    for (int v = 0; v < VALVES; v++) {
        char s = valve_state(v);
        n += (size_t)snprintf(out + n, len - n, "%s%s", v ? "," : "",
                              s == 'v' ? "vent" : s == 'h' ? "hold" : "float");
    }
}

static int all_safe(void)
{
    for (int p = 0; p < PUMPS; p++)
        if (pump_tenths(p) != 0)
            return 0;
    for (int v = 0; v < VALVES; v++)
        if (valve_state(v) != 'v')
            return 0;
    return 1;
}

static void on_rx(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    if ((value & 0xFF) == '\n')
        printf("rx t_us=%llu\n", (unsigned long long)t_us());
}

/* ---- the wire: a pseudo-terminal on one end, the simulated UART on the other ---------- */

static int master = -1;
static int xoff;
static avr_irq_t *uart_input;
static uint8_t inbuf[4096];
static ssize_t in_len, in_at;

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)value, (void)param;
    xoff = 0;
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)value, (void)param;
    xoff = 1;
}

/* The firmware's baud, from its UART registers; 0 before it set one. */
static double firmware_baud(void)
{
    uint16_t ubrr = reg16(UBRR0L_) & 0x0FFF;
    int u2x = (avr->data[UCSR0A_] & 0x02) != 0;
    return (double)avr->frequency / ((u2x ? 8.0 : 16.0) * (ubrr + 1));
}

/* Linux's termios2, whose c_ospeed holds any baud (the serialport crate sets one with
 * BOTHER, which cfgetospeed cannot tell); declared here, as <asm/termbits.h> clashes with
 * <termios.h>. */
struct termios2_ {
    tcflag_t c_iflag, c_oflag, c_cflag, c_lflag;
    cc_t c_line;
    cc_t c_cc[19];
    speed_t c_ispeed, c_ospeed;
};

/* The baud the host set on its end of the terminal (the pair shares one termios). */
static double host_baud(void)
{
    struct termios2_ t;
    if (ioctl(master, _IOR('T', 0x2A, struct termios2_), &t) != 0)
        return 0;
    return t.c_ospeed;
}

/* A byte as the other end receives it: itself at matching bauds, else garbage with its top
 * bit set (what a UART makes of a frame at another speed is rarely ASCII). */
static uint8_t over_the_wire(uint8_t byte)
{
    double ours = firmware_baud(), theirs = host_baud();
    if (theirs > 0 && ours / theirs > 0.95 && ours / theirs < 1.05)
        return byte;
    return (uint8_t)(0x80 | (byte * 37 + 11));
}

static void pump_input(void)
{
    if (in_at == in_len) {
        in_len = read(master, inbuf, sizeof inbuf);
        in_at = 0;
        if (in_len < 0)
            in_len = 0; /* EAGAIN: nothing written; EIO: nobody has the port open */
    }
    while (!xoff && in_at < in_len)
        avr_raise_irq(uart_input, over_the_wire(inbuf[in_at++]));
}

static char tx_line[256];
static size_t tx_len;

static void on_tx(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    char c = (char)(value & 0xFF);
    uint8_t sent = over_the_wire((uint8_t)c);
    /* A host that does not read loses bytes, as a full serial buffer would. */
    (void)!write(master, &sent, 1);
    if (c == '\n') {
        tx_line[tx_len] = 0;
        printf("tx t_us=%llu %s\n", (unsigned long long)t_us(), tx_line);
        tx_len = 0;
    } else if (tx_len < sizeof tx_line - 1) {
        tx_line[tx_len++] = c;
    }
}

/* `adc <channel> <mV>` lines from stdin, without blocking. */
static avr_irq_t *adc_input;
static char cmd[128];
static size_t cmd_len;

static void read_commands(void)
{
    char c;
    while (read(0, &c, 1) == 1) {
        if (c != '\n') {
            if (cmd_len < sizeof cmd - 1)
                cmd[cmd_len++] = c;
            continue;
        }
        cmd[cmd_len] = 0;
        cmd_len = 0;
        unsigned channel, mv;
        if (sscanf(cmd, "adc %u %u", &channel, &mv) == 2 && channel < 8 && mv <= 5000) {
            avr_raise_irq(adc_input + channel, mv);
            printf("adc t_us=%llu channel=%u mv=%u\n", (unsigned long long)t_us(), channel, mv);
        } else {
            printf("bad command: %s\n", cmd);
        }
    }
}

static double wall_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        fprintf(stderr, "usage: %s FIRMWARE.elf [SECONDS]\n", argv[0]);
        return 2;
    }
    double limit_s = argc > 2 ? atof(argv[2]) : 600;
    elf_firmware_t f;
    memset(&f, 0, sizeof f);
    if (elf_read_firmware(argv[1], &f) != 0) {
        fprintf(stderr, "%s: cannot read the firmware\n", argv[1]);
        return 1;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) {
        fprintf(stderr, "simavr has no atmega328p\n");
        return 1;
    }
    avr_init(avr);
    avr->frequency = 16000000;
    avr_load_firmware(avr, &f);
    avr->frequency = 16000000;
    avr->avcc = avr->vcc = 5000;
    adc_input = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0);
    fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);

    int slave;
    char name[128];
    if (openpty(&master, &slave, name, NULL, NULL) != 0) {
        perror("openpty");
        return 1;
    }
    /* Raw, as a serial port is; the slave stays open here so that the terminal survives the
     * host closing and reopening it. */
    struct termios raw;
    tcgetattr(slave, &raw);
    cfmakeraw(&raw);
    tcsetattr(slave, TCSANOW, &raw);
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(uart_input, on_rx, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_tx, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), on_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), on_xoff, NULL);
    printf("pty %s\n", name);
    fflush(stdout);

    char last[128] = "", now[128];
    uint8_t last_regs[16];
    memset(last_regs, 0xFF, sizeof last_regs);
    uint64_t reset_cycle = 0;
    int booted = 0;
    uint8_t last_mcusr = 0;
    avr_flashaddr_t last_pc = 0;
    double start = wall_s(), lag_reported = 0;
    for (uint64_t step = 0;; step++) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            printf("stopped t_us=%llu state=%d\n", (unsigned long long)t_us(), state);
            return 1;
        }
        /* A reset puts the program counter back at 0 and sets its cause in MCUSR. */
        if (avr->pc == 0 && last_pc != 0) {
            reset_cycle = avr->cycle;
            booted = 0;
        }
        last_pc = avr->pc;
        uint8_t mcusr = avr->data[MCUSR_];
        if (mcusr != last_mcusr && mcusr) {
            printf("reset t_us=%llu mcusr=0x%02x\n", (unsigned long long)t_us(), mcusr);
            reset_cycle = avr->cycle;
            booted = 0;
        }
        last_mcusr = mcusr;
        if (!booted && all_safe()) {
            booted = 1;
            printf("boot t_us=%llu vented_after_cycles=%llu\n", (unsigned long long)t_us(),
                   (unsigned long long)(avr->cycle - reset_cycle));
        }
        /* The registers the outputs are made of; decoded only when one changed, since this
         * runs after every instruction. */
        uint8_t regs[] = {
            avr->data[DDRB_],   avr->data[PORTB_],     avr->data[PORTC_ - 1], avr->data[PORTC_],
            avr->data[PORTD_ - 1], avr->data[PORTD_],  avr->data[TCCR1A_],    avr->data[OCR1AL_],
            avr->data[OCR1AL_ + 1], avr->data[OCR1BL_], avr->data[OCR1BL_ + 1], avr->data[ICR1L_],
            avr->data[ICR1L_ + 1], avr->data[TCCR2A_], avr->data[OCR2A_], avr->data[OCR2B_],
        };
        if (memcmp(regs, last_regs, sizeof regs) != 0) {
            memcpy(last_regs, regs, sizeof regs);
            describe(now, sizeof now);
            if (strcmp(now, last) != 0) {
                printf("out t_us=%llu %s\n", (unsigned long long)t_us(), now);
                strcpy(last, now);
            }
        }
        if (step % 256 == 0) {
            pump_input();
            read_commands();
            fflush(stdout);
            double sim = (double)avr->cycle / avr->frequency, wall = wall_s() - start;
            if (sim > limit_s)
                return 0;
            if (sim > wall + 0.001) {
                struct timespec ts = {0, (long)((sim - wall) * 1e9)};
                nanosleep(&ts, NULL);
            } else if (wall - sim > 0.05 && wall - lag_reported > 1) {
                printf("lag t_us=%llu behind_ms=%.0f\n", (unsigned long long)t_us(), (wall - sim) * 1e3);
                lag_reported = wall;
            }
        }
    }
}
