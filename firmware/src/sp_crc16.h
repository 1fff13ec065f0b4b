/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor (check 0x29B1). */
#ifndef SP_CRC16_H
#define SP_CRC16_H

#include <stddef.h>
#include <stdint.h>

#define SP_CRC16_INIT 0xFFFFu

uint16_t sp_crc16_update(uint16_t crc, const uint8_t *data, size_t n);
uint16_t sp_crc16(const uint8_t *data, size_t n);

#endif
