/* Minimal ARM semihosting (the debugger's or QEMU's console and exit), vendor-neutral. */
#ifndef QB_SEMIHOSTING_H
#define QB_SEMIHOSTING_H

/* Writes a NUL-terminated string to the host's standard output (":tt", SYS_WRITE). */
void sh_write(const char *s);

/* Ends the program with an exit code (SYS_EXIT_EXTENDED; QEMU exits with it). */
void sh_exit(int code) __attribute__((noreturn));

#endif
