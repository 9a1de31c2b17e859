/* The softtrack line protocol, board side: see line_core.h. */
#include "line_core.h"
#include "line_hw.h"

/* ---- sending ---------------------------------------------------------------------- */

static const char HEX[] = "0123456789ABCDEF";

/* Append `s` to `out` at `*n`, as far as it fits. */
static void put(char *out, uint8_t *n, const char *s)
{
    while (*s && *n < LINE_MAX)
        out[(*n)++] = *s++;
}

static void put_uint(char *out, uint8_t *n, uint32_t v)
{
    char digits[11];
    uint8_t k = 0;
    do {
        digits[k++] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    while (k && *n < LINE_MAX)
        out[(*n)++] = digits[--k];
}

/* Frame the body in `out[0..n]` with its checksum and newline, and send it. */
static void send(char *out, uint8_t n)
{
    uint8_t sum = 0;
    for (uint8_t i = 0; i < n; i++)
        sum ^= (uint8_t)out[i];
    out[n++] = '*';
    out[n++] = HEX[sum >> 4];
    out[n++] = HEX[sum & 15];
    out[n++] = '\n';
    hw_send(out, n);
}

/* Room for the longest body, then "*XX\n". */
typedef char line_out[LINE_MAX + 4];

static void send_hello(const struct line_board *b)
{
    line_out out;
    uint8_t n = 0;
    put(out, &n, "HELLO softtrack-line ");
    put_uint(out, &n, LINE_VERSION);
    put(out, &n, " pumps=");
    put_uint(out, &n, b->pumps);
    put(out, &n, " valves=");
    put_uint(out, &n, b->valves);
    put(out, &n, " adc=");
    put_uint(out, &n, b->adcs);
    send(out, n);
}

/* `ADC <v0> <v1> ...`: every channel's newest reading. */
static void send_adc(const struct line_board *b)
{
    line_out out;
    uint8_t n = 0;
    put(out, &n, "ADC");
    for (uint8_t i = 0; i < b->adcs; i++) {
        put(out, &n, " ");
        put_uint(out, &n, hw_adc(i));
    }
    send(out, n);
}

static void send_word(const char *word, const char *text, uint32_t number, int with_number)
{
    line_out out;
    uint8_t n = 0;
    put(out, &n, word);
    put(out, &n, text);
    if (with_number)
        put_uint(out, &n, number);
    send(out, n);
}

/* ---- outputs ---------------------------------------------------------------------- */

static void go_safe(struct line_board *b)
{
    for (uint8_t i = 0; i < b->pumps; i++) {
        b->duty[i] = 0;
        hw_pump(i, 0);
    }
    for (uint8_t i = 0; i < b->valves; i++) {
        b->vented[i] = 1;
        hw_valve(i, 1);
    }
}

int line_is_safe(const struct line_board *b)
{
    for (uint8_t i = 0; i < b->pumps; i++)
        if (b->duty[i])
            return 0;
    for (uint8_t i = 0; i < b->valves; i++)
        if (!b->vented[i])
            return 0;
    return 1;
}

void line_start(struct line_board *b, uint8_t pumps, uint8_t valves, uint8_t adcs, uint32_t now_ms,
                const char *why)
{
    b->pumps = pumps > LINE_MAX_PUMPS ? LINE_MAX_PUMPS : pumps;
    b->valves = valves > LINE_MAX_VALVES ? LINE_MAX_VALVES : valves;
    b->adcs = adcs > LINE_MAX_ADC ? LINE_MAX_ADC : adcs;
    go_safe(b);
    b->watchdog_ms = LINE_WDT_DEFAULT_MS;
    b->last_heard_ms = now_ms;
    b->len = 0;
    b->spoiled = 0;
    b->ignored = 0;
    b->trips = 0;
    if (why)
        send_word("VENTED ", why, 0, 0);
    send_hello(b);
}

/* ---- parsing ---------------------------------------------------------------------- */

/* A decimal number of 1 to 10 digits and nothing else, at most `max`. */
static int parse_uint(const char *s, uint32_t max, uint32_t *out)
{
    uint32_t v = 0;
    uint8_t digits = 0;
    if (!*s)
        return 0;
    for (; *s; s++) {
        if (*s < '0' || *s > '9' || ++digits > 10)
            return 0;
        uint32_t d = (uint32_t)(*s - '0');
        if (v > (max - d) / 10)
            return 0;
        v = v * 10 + d;
    }
    *out = v;
    return 1;
}

/* A duty in percent, 0 to 100, with any number of decimals ("42", "42.5", "7.25"), as
 * tenths of a percent rounded half up; above 100 by any amount is refused. */
static int parse_percent(const char *s, uint16_t *tenths)
{
    uint32_t whole = 0;
    uint8_t digits = 0;
    for (; *s >= '0' && *s <= '9'; s++) {
        if (++digits > 3)
            return 0;
        whole = whole * 10 + (uint32_t)(*s - '0');
    }
    uint8_t first = 0, round = 0, more = 0;
    if (*s == '.') {
        s++;
        uint8_t k = 0;
        for (; *s >= '0' && *s <= '9'; s++, k++) {
            uint8_t d = (uint8_t)(*s - '0');
            if (k == 0)
                first = d;
            else if (k == 1)
                round = d >= 5;
            if (d)
                more = 1;
        }
        if (k == 0)
            return 0;
    }
    if (*s || digits == 0 || whole > 100 || (whole == 100 && more))
        return 0;
    uint16_t t = (uint16_t)(whole * 10 + first + round);
    *tenths = t > 1000 ? 1000 : t;
    return 1;
}

/* Split the body at single spaces into at most `max` words; the number of words, or -1 for
 * an empty word (two spaces, or one at either end) or too many words. */
static int split(char *body, char **words, int max)
{
    int n = 0;
    char *start = body;
    for (char *p = body;; p++) {
        if (*p == ' ' || *p == 0) {
            int end = *p == 0;
            if (p == start || n == max)
                return -1;
            words[n++] = start;
            *p = 0;
            if (end)
                return n;
            start = p + 1;
        }
    }
}

static int from_hex(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1; /* lower case too: 'a' and 'A' differ by one bit */
}

static int streq(const char *a, const char *b)
{
    while (*a && *a == *b)
        a++, b++;
    return *a == *b;
}

/* Act on one received line (without its '\n'); whether it was valid. */
static int handle(struct line_board *b, char *line, uint8_t len)
{
    if (len && line[len - 1] == '\r')
        line[--len] = 0;
    /* The checksum follows the last '*'. */
    int star = -1;
    for (int i = 0; i < len; i++)
        if (line[i] == '*')
            star = i;
    if (star < 0 || len - star != 3)
        return 0;
    int hi = from_hex(line[star + 1]), lo = from_hex(line[star + 2]);
    if (hi < 0 || lo < 0)
        return 0;
    uint8_t sum = 0;
    for (int i = 0; i < star; i++)
        sum ^= (uint8_t)line[i];
    if (sum != (uint8_t)(hi << 4 | lo))
        return 0;
    line[star] = 0;

    char *w[4];
    int n = split(line, w, 4);
    uint32_t k, v;
    uint16_t tenths;
    if (n == 3 && streq(w[0], "PWM")) {
        if (!parse_uint(w[1], 255, &k) || !parse_percent(w[2], &tenths))
            return 0;
        if (k >= b->pumps) {
            send_word("ERR ", "no pump ", k, 1);
            return 1;
        }
        b->duty[k] = tenths;
        hw_pump((uint8_t)k, tenths);
    } else if (n == 3 && streq(w[0], "VALVE")) {
        int vent = streq(w[2], "VENT");
        if (!parse_uint(w[1], 255, &k) || !(vent || streq(w[2], "HOLD")))
            return 0;
        if (k >= b->valves) {
            send_word("ERR ", "no valve ", k, 1);
            return 1;
        }
        b->vented[k] = (uint8_t)vent;
        hw_valve((uint8_t)k, (uint8_t)vent);
    } else if (n == 1 && streq(w[0], "SAFE")) {
        go_safe(b);
        send_hello(b);
    } else if (n == 2 && streq(w[0], "HB")) {
        if (!parse_uint(w[1], 0xFFFFFFFFu, &v))
            return 0;
        send_word("ACK ", "", v, 1);
        if (b->adcs)
            send_adc(b);
    } else if (n == 2 && streq(w[0], "WDT")) {
        if (!parse_uint(w[1], LINE_WDT_MAX_MS, &v) || v < LINE_WDT_MIN_MS)
            return 0;
        b->watchdog_ms = (uint16_t)v;
    } else {
        return 0;
    }
    return 1;
}

void line_byte(struct line_board *b, uint8_t byte, uint32_t now_ms)
{
    if (byte == '\n') {
        b->buf[b->len] = 0;
        if (!b->spoiled && handle(b, b->buf, b->len))
            b->last_heard_ms = now_ms;
        else
            b->ignored++;
        b->len = 0;
        b->spoiled = 0;
        return;
    }
    if (byte >= 0x80 || b->len >= LINE_MAX)
        b->spoiled = 1;
    else
        b->buf[b->len++] = (char)byte;
}

void line_tick(struct line_board *b, uint32_t now_ms)
{
    /* Unsigned: right across the 49-day wrap of a ms counter. */
    if ((uint32_t)(now_ms - b->last_heard_ms) > b->watchdog_ms && !line_is_safe(b)) {
        go_safe(b);
        b->trips++;
        send_word("VENTED ", "watchdog", 0, 0);
    }
}
