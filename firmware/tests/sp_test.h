/* A tiny test harness: CHECK records failures, RUN runs a test, sp_test_summary prints
 * "kernels: N passed, M failed" and returns M. Output through sp_port (host stdout / board UART). */
#ifndef SP_TEST_H
#define SP_TEST_H

#include "sp_print.h"

static int sp_test_failed_checks;
static int sp_test_passed, sp_test_failed;

#define CHECK(cond)                                             \
    do {                                                        \
        if (!(cond)) {                                          \
            if (sp_test_failed_checks < 20) {                   \
                sp_print("  check failed: " #cond " at line "); \
                sp_print_int(__LINE__);                         \
                sp_print("\n");                                 \
            }                                                   \
            sp_test_failed_checks++;                            \
        }                                                       \
    } while (0)

#define RUN(fn)                                    \
    do {                                           \
        const int before_ = sp_test_failed_checks; \
        fn();                                      \
        if (sp_test_failed_checks == before_) {    \
            sp_test_passed++;                      \
        } else {                                   \
            sp_test_failed++;                      \
            sp_print("FAIL " #fn "\n");            \
        }                                          \
    } while (0)

static int sp_test_summary(const char *name)
{
    sp_print(name);
    sp_print(": ");
    sp_print_int(sp_test_passed);
    sp_print(" passed, ");
    sp_print_int(sp_test_failed);
    sp_print(" failed\n");
    return sp_test_failed;
}

#endif /* SP_TEST_H */
