/* Minimal text output over sp_port_write (no printf, no float). */
#ifndef SP_PRINT_H
#define SP_PRINT_H

#include <stdint.h>

void sp_print(const char *s);
void sp_print_int(int32_t v);
void sp_print_uint(uint32_t v);
void sp_print_kv(const char *key, int32_t v); /* " key=v" */

#endif /* SP_PRINT_H */
