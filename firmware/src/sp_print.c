#include "sp_print.h"

#include "sp_port.h"

void sp_print(const char *s)
{
    int n = 0;
    while (s[n]) n++;
    sp_port_write((const uint8_t *)s, n);
}

void sp_print_uint(uint32_t v)
{
    char buf[11];
    int i = 10;
    buf[i] = 0;
    do {
        buf[--i] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    sp_print(buf + i);
}

void sp_print_int(int32_t v)
{
    if (v < 0) {
        sp_print("-");
        sp_print_uint((uint32_t)0 - (uint32_t)v);
    } else {
        sp_print_uint((uint32_t)v);
    }
}

void sp_print_kv(const char *key, int32_t v)
{
    sp_print(" ");
    sp_print(key);
    sp_print("=");
    sp_print_int(v);
}
