/* What the C tests share: CHECK(cond, fmt, ...) prints the failed condition, the message and
 * the library's last error, and exits 1. */
#ifndef HRMAP_TEST_CHECK_H
#define HRMAP_TEST_CHECK_H

#include <stdio.h>
#include <stdlib.h>

#include "hrmap.h"

#define CHECK(cond, ...)                                                             \
    do {                                                                             \
        if (!(cond)) {                                                               \
            fprintf(stderr, "%s:%d: check failed: %s: ", __FILE__, __LINE__, #cond); \
            fprintf(stderr, __VA_ARGS__);                                            \
            fprintf(stderr, " (last error: %s)\n", hrmap_last_error());              \
            exit(1);                                                                 \
        }                                                                            \
    } while (0)

#endif
