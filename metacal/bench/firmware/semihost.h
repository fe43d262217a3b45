/* ARM semihosting calls used by metacal's target bench (QEMU -semihosting). */
#ifndef METACAL_SEMIHOST_H
#define METACAL_SEMIHOST_H
void sh_puts(const char *s);        /* SYS_WRITE0 to the host console */
void sh_exit(int status) __attribute__((noreturn));   /* SYS_EXIT: 0 ok, else failure */
#endif
