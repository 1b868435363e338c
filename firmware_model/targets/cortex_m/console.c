/* console.c - text lines and the command line over semihosting (see console.h). */
#include "console.h"
#include "semihost.h"

/* ---- text output ------------------------------------------------------ */

void put_str(line_t *line, const char *s)
{
    while (*s != '\0' && line->len + 1u < sizeof line->text) {
        line->text[line->len++] = *s++;
    }
    line->text[line->len] = '\0';
}

void put_u32(line_t *line, uint32_t x)
{
    char digits[11];
    size_t n = 0;
    do {
        digits[n++] = (char)('0' + x % 10u);
        x /= 10u;
    } while (x != 0u);
    while (n > 0u && line->len + 1u < sizeof line->text) {
        line->text[line->len++] = digits[--n];
    }
    line->text[line->len] = '\0';
}

void put_i32(line_t *line, int32_t x)
{
    if (x < 0) {
        put_str(line, "-");
        put_u32(line, 0u - (uint32_t)x);
    } else {
        put_u32(line, (uint32_t)x);
    }
}

void emit(line_t *line)
{
    put_str(line, "\n");
    semihost_write0(line->text);
    line->len = 0;
    line->text[0] = '\0';
}

void say(const char *text)
{
    line_t line = {{0}, 0};
    put_str(&line, text);
    emit(&line);
}

/* ---- command line ----------------------------------------------------- */

/* Splits the command line in place; the number of words (at most max). */
int split_words(char *text, char *words[], int max)
{
    int n = 0;
    while (*text != '\0' && n < max) {
        while (*text == ' ') { *text++ = '\0'; }
        if (*text == '\0') { break; }
        words[n++] = text;
        while (*text != ' ' && *text != '\0') { ++text; }
    }
    while (*text == ' ') { *text++ = '\0'; }
    return n;
}

/* A small decimal, or -1. */
int32_t parse_small(const char *s)
{
    int32_t value = 0;
    if (*s == '\0') { return -1; }
    for (; *s != '\0'; ++s) {
        if (*s < '0' || *s > '9' || value > 1000) { return -1; }
        value = 10 * value + (*s - '0');
    }
    return value;
}
