/* Unit tests of the protocol core on the host: every message, every way a line is refused,
 * the watchdog. `make test` runs them; any failure prints the line and exits non-zero. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "line_core.h"
#include "line_hw.h"

/* ---- line_hw.h in memory -------------------------------------------------------------- */

static int pump_calls, valve_calls;
static uint16_t pump[LINE_MAX_PUMPS];
static int valve[LINE_MAX_VALVES];
static char sent[4096];
static size_t sent_len;

void hw_pump(uint8_t p, uint16_t tenths)
{
    pump_calls++;
    pump[p] = tenths;
}

void hw_valve(uint8_t v, uint8_t vent)
{
    valve_calls++;
    valve[v] = vent;
}

static uint16_t adc[LINE_MAX_ADC];

uint16_t hw_adc(uint8_t channel)
{
    return adc[channel];
}

void hw_send(const char *bytes, uint8_t len)
{
    if (sent_len + len < sizeof sent) {
        memcpy(sent + sent_len, bytes, len);
        sent_len += len;
        sent[sent_len] = 0;
    }
}

/* ---- helpers ---------------------------------------------------------------------------- */

static int failures;
#define CHECK(cond)                                                                      \
    do {                                                                                 \
        if (!(cond)) {                                                                   \
            fprintf(stderr, "%s:%d: %s failed (sent: \"%s\")\n", __FILE__, __LINE__, #cond, sent); \
            failures++;                                                                  \
        }                                                                                \
    } while (0)

/* `body*XX\n`, as the host frames it. */
static const char *framed(const char *body)
{
    static char out[256];
    unsigned sum = 0;
    for (const char *p = body; *p; p++)
        sum ^= (unsigned char)*p;
    snprintf(out, sizeof out, "%s*%02X\n", body, sum);
    return out;
}

static void feed_raw(struct line_board *b, const char *bytes, uint32_t now)
{
    for (const char *p = bytes; *p; p++)
        line_byte(b, (uint8_t)*p, now);
}

static void feed(struct line_board *b, const char *body, uint32_t now)
{
    feed_raw(b, framed(body), now);
}

static void clear_sent(void)
{
    sent_len = 0;
    sent[0] = 0;
}

/* Whether every line sent so far has a valid checksum, and the bodies, joined by '|',
 * equal `want`. */
static int sent_is(const char *want)
{
    char bodies[4096] = "";
    char copy[4096];
    strcpy(copy, sent);
    for (char *line = strtok(copy, "\n"); line; line = strtok(NULL, "\n")) {
        char *star = strrchr(line, '*');
        if (!star || strlen(star) != 3)
            return 0;
        unsigned sum = 0, got = 0;
        for (char *p = line; p < star; p++)
            sum ^= (unsigned char)*p;
        if (sscanf(star + 1, "%2X", &got) != 1 || got != sum)
            return 0;
        *star = 0;
        if (*bodies)
            strcat(bodies, "|");
        strcat(bodies, line);
    }
    if (strcmp(bodies, want) != 0) {
        fprintf(stderr, "  sent  %s\n  wanted %s\n", bodies, want);
        return 0;
    }
    return 1;
}

static struct line_board started(void)
{
    struct line_board b;
    memset(&b, 0xA5, sizeof b); /* what was in RAM must not matter */
    memset(pump, 0xFF, sizeof pump);
    memset(valve, 0, sizeof valve);
    clear_sent();
    line_start(&b, 2, 2, 0, 1000, NULL);
    return b;
}

/* ---- tests ------------------------------------------------------------------------------ */

static void power_up_is_vented_then_hello(void)
{
    pump_calls = valve_calls = 0;
    struct line_board b = started();
    CHECK(sent_is("HELLO softtrack-line 2 pumps=2 valves=2 adc=0"));
    CHECK(pump[0] == 0 && pump[1] == 0 && valve[0] == 1 && valve[1] == 1);
    CHECK(pump_calls == 2 && valve_calls == 2);
    CHECK(line_is_safe(&b) && b.watchdog_ms == LINE_WDT_DEFAULT_MS);
    clear_sent();
    line_start(&b, 2, 2, 0, 0, "chip-watchdog");
    CHECK(sent_is("VENTED chip-watchdog|HELLO softtrack-line 2 pumps=2 valves=2 adc=0"));
}

static void pwm_sets_a_duty_in_tenths(void)
{
    struct line_board b = started();
    clear_sent();
    const struct {
        const char *percent;
        uint16_t tenths;
    } ok[] = {{"42.5", 425}, {"0", 0}, {"100", 1000}, {"100.0", 1000}, {"7.25", 73}, {"7.24", 72},
              {"0.0", 0},    {"99.96", 1000}, {"3", 30}, {"42.5000", 425}};
    for (size_t i = 0; i < sizeof ok / sizeof ok[0]; i++) {
        char body[64];
        snprintf(body, sizeof body, "PWM 1 %s", ok[i].percent);
        feed(&b, body, 1001);
        CHECK(b.duty[1] == ok[i].tenths && pump[1] == ok[i].tenths);
    }
    CHECK(sent_is(""));
    CHECK(b.ignored == 0);
}

static void a_bad_pwm_is_ignored(void)
{
    const char *bad[] = {"PWM 0 101",  "PWM 0 100.05", "PWM 0 1000", "PWM 0 -1",  "PWM 0 42.", "PWM 0 .5",
                         "PWM 0 4a",   "PWM 0",        "PWM 0 1 2",  "PWM x 50",  "PWM 256 5", "PWM  0 5",
                         "PWM 0 5 ",   "pwm 0 5",      "PWM 0 1e1",  "PWM 0 +5"};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        struct line_board b = started();
        feed(&b, "PWM 0 12.5", 1000);
        clear_sent();
        feed(&b, bad[i], 1100);
        CHECK(b.duty[0] == 125 && pump[0] == 125);
        CHECK(b.ignored == 1);
        CHECK(b.last_heard_ms == 1000);
        CHECK(sent_is(""));
        if (b.ignored != 1)
            fprintf(stderr, "  for \"%s\"\n", bad[i]);
    }
}

static void a_pump_or_valve_the_board_lacks_is_refused_with_err(void)
{
    struct line_board b = started();
    clear_sent();
    feed(&b, "PWM 2 10.0", 1500);
    feed(&b, "VALVE 7 HOLD", 1501);
    CHECK(sent_is("ERR no pump 2|ERR no valve 7"));
    /* Understood, so heard: the watchdog counts from it. */
    CHECK(b.last_heard_ms == 1501 && b.ignored == 0 && line_is_safe(&b));
}

static void valves_hold_and_vent(void)
{
    struct line_board b = started();
    clear_sent();
    feed(&b, "VALVE 1 HOLD", 1001);
    CHECK(b.vented[1] == 0 && valve[1] == 0 && b.vented[0] == 1);
    feed(&b, "VALVE 1 VENT", 1002);
    CHECK(b.vented[1] == 1 && valve[1] == 1);
    feed(&b, "VALVE 0 OPEN", 1003);
    feed(&b, "VALVE 0 hold", 1003);
    CHECK(b.vented[0] == 1 && b.ignored == 2);
    CHECK(sent_is(""));
}

static void safe_vents_everything_and_says_hello(void)
{
    struct line_board b = started();
    feed(&b, "PWM 0 50.0", 1001);
    feed(&b, "PWM 1 60.0", 1001);
    feed(&b, "VALVE 0 HOLD", 1001);
    feed(&b, "VALVE 1 HOLD", 1001);
    CHECK(!line_is_safe(&b));
    clear_sent();
    feed(&b, "SAFE", 1002);
    CHECK(line_is_safe(&b) && pump[0] == 0 && pump[1] == 0 && valve[0] == 1 && valve[1] == 1);
    CHECK(sent_is("HELLO softtrack-line 2 pumps=2 valves=2 adc=0"));
    clear_sent();
    feed(&b, "SAFE 1", 1003);
    CHECK(sent_is("") && b.ignored == 1);
}

static void heartbeats_are_acknowledged(void)
{
    struct line_board b = started();
    clear_sent();
    feed(&b, "HB 0", 1001);
    feed(&b, "HB 17", 1002);
    feed(&b, "HB 4294967295", 1003);
    CHECK(sent_is("ACK 0|ACK 17|ACK 4294967295"));
    clear_sent();
    feed(&b, "HB 4294967296", 1004);
    feed(&b, "HB", 1004);
    feed(&b, "HB -1", 1004);
    feed(&b, "HB 12345678901", 1004);
    CHECK(sent_is("") && b.ignored == 4 && b.last_heard_ms == 1003);
}

static void each_ack_is_followed_by_every_channels_reading(void)
{
    struct line_board b;
    clear_sent();
    line_start(&b, 4, 4, 4, 1000, NULL);
    CHECK(sent_is("HELLO softtrack-line 2 pumps=4 valves=4 adc=4"));
    adc[0] = 0, adc[1] = 7, adc[2] = 512, adc[3] = 1023;
    clear_sent();
    feed(&b, "HB 5", 1001);
    CHECK(sent_is("ACK 5|ADC 0 7 512 1023"));
    adc[1] = 8;
    clear_sent();
    feed(&b, "HB 6", 1002);
    feed(&b, "PWM 3 10", 1002);
    CHECK(sent_is("ACK 6|ADC 0 8 512 1023") && pump[3] == 100);
    /* The longest ADC line of the most channels fits a line. */
    clear_sent();
    line_start(&b, 4, 4, 200, 1000, NULL);
    for (int i = 0; i < LINE_MAX_ADC; i++)
        adc[i] = 1023;
    clear_sent();
    feed(&b, "HB 4294967295", 1001);
    CHECK(sent_is("ACK 4294967295|ADC 1023 1023 1023 1023 1023 1023 1023 1023"));
}

static void wdt_sets_the_watchdog_within_its_range(void)
{
    struct line_board b = started();
    clear_sent();
    feed(&b, "WDT 20", 1001);
    CHECK(b.watchdog_ms == 20);
    feed(&b, "WDT 5000", 1001);
    CHECK(b.watchdog_ms == 5000);
    feed(&b, "WDT 19", 1001);
    feed(&b, "WDT 5001", 1001);
    feed(&b, "WDT 0", 1001);
    CHECK(b.watchdog_ms == 5000 && b.ignored == 3);
    CHECK(sent_is(""));
}

static void a_line_whose_checksum_fails_is_ignored(void)
{
    struct line_board b = started();
    clear_sent();
    feed_raw(&b, "PWM 0 50.0*00\n", 1001);  /* wrong sum */
    feed_raw(&b, "PWM 0 50.0\n", 1001);     /* none */
    feed_raw(&b, "PWM 0 50.0*6\n", 1001);   /* one digit */
    feed_raw(&b, "PWM 0 50.0*6B0\n", 1001); /* three */
    char lower[64];
    strcpy(lower, framed("HB 1")); /* HB 1*1B */
    CHECK(strchr(lower, 'B') != NULL);
    for (char *p = strchr(lower, '*'); *p; p++)
        if (*p >= 'A' && *p <= 'F')
            *p = (char)(*p - 'A' + 'a');
    feed_raw(&b, lower, 1001); /* lower-case hex */
    CHECK(b.duty[0] == 0 && sent_is(""));
    CHECK(b.ignored == 5);
    /* And one flipped bit in the body. */
    char flipped[64];
    strcpy(flipped, framed("PWM 0 50.0"));
    flipped[6] ^= 0x01;
    feed_raw(&b, flipped, 1001);
    CHECK(b.duty[0] == 0);
    /* A CR before the newline is allowed; a message with the sum of another is not. */
    char crlf[64];
    strcpy(crlf, framed("PWM 0 50.0"));
    strcpy(crlf + strlen(crlf) - 1, "\r\n");
    feed_raw(&b, crlf, 1002);
    CHECK(b.duty[0] == 500 && b.last_heard_ms == 1002);
}

static void long_and_non_ascii_lines_are_dropped_whole(void)
{
    struct line_board b = started();
    clear_sent();
    /* PWM with zeros padding its decimals: valid at exactly LINE_MAX bytes. */
    char body[128] = "PWM 0 33.";
    while (strlen(body) < LINE_MAX - 3)
        strcat(body, "0");
    CHECK(strlen(framed(body)) == LINE_MAX + 1);
    feed(&b, body, 1001);
    CHECK(b.duty[0] == 330);
    strcpy(body, "PWM 0 44.");
    while (strlen(body) < LINE_MAX - 2)
        strcat(body, "0");
    feed(&b, body, 1002);
    CHECK(b.duty[0] == 330 && b.ignored == 1);
    /* The next line after an over-long one is read normally. */
    feed(&b, "PWM 0 44.0", 1003);
    CHECK(b.duty[0] == 440);
    feed_raw(&b, "PWM 0 5\xc3\xa9\n", 1004);
    CHECK(b.duty[0] == 440 && b.ignored == 2);
    feed(&b, "", 1005);
    feed_raw(&b, "\n", 1005);
    CHECK(b.ignored == 4);
    CHECK(sent_is(""));
}

static void the_watchdog_vents_once_after_its_time_without_a_valid_line(void)
{
    struct line_board b = started();
    feed(&b, "PWM 0 80.0", 2000);
    feed(&b, "VALVE 0 HOLD", 2000);
    clear_sent();
    line_tick(&b, 2200); /* exactly the watchdog time: not yet */
    CHECK(!line_is_safe(&b));
    feed_raw(&b, "HB 1*00\n", 2150); /* a bad line is not heard */
    line_tick(&b, 2201);
    CHECK(line_is_safe(&b) && pump[0] == 0 && valve[0] == 1 && b.trips == 1);
    CHECK(sent_is("VENTED watchdog"));
    clear_sent();
    line_tick(&b, 2500);
    line_tick(&b, 90000);
    CHECK(sent_is("") && b.trips == 1); /* nothing more to vent */
    /* A valid line restarts the count. */
    feed(&b, "PWM 1 10.0", 3000);
    line_tick(&b, 3150);
    feed(&b, "HB 2", 3150);
    line_tick(&b, 3349);
    CHECK(b.duty[1] == 100);
    line_tick(&b, 3351);
    CHECK(b.duty[1] == 0 && b.trips == 2);
}

static void the_watchdog_counts_across_the_ms_counter_wrapping(void)
{
    struct line_board b = started();
    feed(&b, "WDT 50", 0xFFFFFFF0u);
    feed(&b, "PWM 0 10.0", 0xFFFFFFF0u);
    line_tick(&b, 20); /* 36 ms later */
    CHECK(b.duty[0] == 100);
    line_tick(&b, 40); /* 56 ms later */
    CHECK(b.duty[0] == 0);
}

static void unknown_words_are_ignored(void)
{
    struct line_board b = started();
    clear_sent();
    feed(&b, "RESET", 1001);
    feed(&b, "HELLO softtrack-line 1 pumps=2 valves=2", 1001);
    feed(&b, "ACK 3", 1001);
    CHECK(sent_is("") && b.ignored == 3);
}

int main(void)
{
    power_up_is_vented_then_hello();
    pwm_sets_a_duty_in_tenths();
    a_bad_pwm_is_ignored();
    a_pump_or_valve_the_board_lacks_is_refused_with_err();
    valves_hold_and_vent();
    safe_vents_everything_and_says_hello();
    heartbeats_are_acknowledged();
    each_ack_is_followed_by_every_channels_reading();
    wdt_sets_the_watchdog_within_its_range();
    a_line_whose_checksum_fails_is_ignored();
    long_and_non_ascii_lines_are_dropped_whole();
    the_watchdog_vents_once_after_its_time_without_a_valid_line();
    the_watchdog_counts_across_the_ms_counter_wrapping();
    unknown_words_are_ignored();
    if (failures) {
        fprintf(stderr, "%d check(s) failed\n", failures);
        return 1;
    }
    printf("line core: 14 tests passed\n");
    return 0;
}
