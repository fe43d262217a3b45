/* ARM semihosting (bkpt 0xAB, operation in r0, argument in r1) for metacal's target bench. */
#include "semihost.h"

static int sh_call(int op, const void *arg) {
  register int r0 __asm__("r0") = op;
  register const void *r1 __asm__("r1") = arg;
  __asm volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}

void sh_puts(const char *s) { sh_call(0x04, s); }

void sh_exit(int status) {
  /* v7-M: r1 holds the reason itself; ADP_Stopped_ApplicationExit exits QEMU with 0 and
     ADP_Stopped_RunTimeErrorUnknown with 1 */
  sh_call(0x18, (const void *)(status == 0 ? 0x20026 : 0x20023));
  for (;;) {}
}
