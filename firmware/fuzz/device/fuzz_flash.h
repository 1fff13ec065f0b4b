/* The device fuzzer's RAM flash store (fuzz_flash.c). */
#ifndef SP_FUZZ_FLASH_H
#define SP_FUZZ_FLASH_H

/* Erase the whole store (every input starts from an erased store) and zero the operation count. */
void fuzz_flash_erase_all(void);
/* Erases and writes since the last fuzz_flash_erase_all. */
extern unsigned fuzz_flash_ops;

#endif /* SP_FUZZ_FLASH_H */
