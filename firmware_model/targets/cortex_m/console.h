/* console.h - what the harness and the processor-in-the-loop image say and read
 * over semihosting: lines of text built without printf, and the command line
 * QEMU passed (-semihosting-config ...,arg=...). */
#ifndef CONSOLE_H
#define CONSOLE_H

#include <stddef.h>
#include <stdint.h>

enum { LINE_MAX = 192 };

typedef struct {
    char text[LINE_MAX];
    size_t len;
} line_t;

void put_str(line_t *line, const char *s);
void put_u32(line_t *line, uint32_t x);
void put_i32(line_t *line, int32_t x);
/* Writes the line and a newline to the console, and empties the line. */
void emit(line_t *line);
/* One line of text. */
void say(const char *text);

/* Splits the command line in place; the number of words (at most max). */
int split_words(char *text, char *words[], int max);
/* A small decimal, or -1. */
int32_t parse_small(const char *s);

#endif /* CONSOLE_H */
