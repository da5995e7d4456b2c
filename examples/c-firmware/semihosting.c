/*
 * ARM semihosting on Armv7-M: `bkpt 0xAB` with the operation in r0 and its parameter block in
 * r1. Text goes to the host's standard output: the file ":tt" opened for writing (SYS_OPEN
 * mode 4, "w"), then SYS_WRITE (QEMU sends SYS_WRITE0 to its debug console, stderr).
 */
#include "semihosting.h"

#include <stdint.h>

#define SYS_OPEN 0x01u
#define SYS_WRITE 0x05u
#define SYS_EXIT_EXTENDED 0x20u
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u
#define MODE_W 4u

static uintptr_t semihost(uintptr_t op, const void *arg) {
    register uintptr_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static intptr_t stdout_handle = -1;

void sh_write(const char *s) {
    uintptr_t block[3];
    uintptr_t len = 0;
    while (s[len] != '\0') {
        len++;
    }
    if (stdout_handle < 0) {
        block[0] = (uintptr_t)":tt";
        block[1] = MODE_W;
        block[2] = 3u;
        stdout_handle = (intptr_t)semihost(SYS_OPEN, block);
        if (stdout_handle < 0) {
            return;
        }
    }
    block[0] = (uintptr_t)stdout_handle;
    block[1] = (uintptr_t)s;
    block[2] = len;
    (void)semihost(SYS_WRITE, block);
}

void sh_exit(int code) {
    uintptr_t block[2];
    block[0] = ADP_STOPPED_APPLICATION_EXIT;
    block[1] = (uintptr_t)(intptr_t)code;
    (void)semihost(SYS_EXIT_EXTENDED, block);
    for (;;) {
    }
}
