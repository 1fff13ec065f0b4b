/* Host port: the flash store's command-line options (ports/host/flash_file.c), parsed by
 * ports/host/port_link.c together with the link options. */
#ifndef SP_FLASH_FILE_H
#define SP_FLASH_FILE_H

/* Option `a` with value `v` (may be NULL): 1 when it was --flash FILE / --cut-after N and was taken
 * (the caller skips the value), 0 when not a flash option, -1 on a bad value (message printed). */
int sp_host_flash_option(const char *a, const char *v);

#endif /* SP_FLASH_FILE_H */
