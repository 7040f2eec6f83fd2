/* Minimal start-up for the Arm MPS2 AN386 (Cortex-M4F) under QEMU: vector table, .data/.bss set-up,
 * FPU on (CPACR) before any float code, newlib's semihosting (librdimon) for stdout and exit. */
#include <stdlib.h>

extern unsigned long _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
#ifndef FLEXBEE_NO_SEMIHOSTING
void initialise_monitor_handles(void);
#endif

void Reset_Handler(void);
void Fault_Handler(void);

/* newlib's exit() calls these without crt0 (-nostartfiles) */
void _init(void) {}
void _fini(void) {}

#define CPACR (*(volatile unsigned long *)0xE000ED88UL)

void Reset_Handler(void) {
    unsigned long *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0;
    CPACR |= 0xFUL << 20; /* full access to CP10 and CP11: the FPU */
    __asm volatile("dsb\n\tisb" ::: "memory");
#ifndef FLEXBEE_NO_SEMIHOSTING
    initialise_monitor_handles();
#endif
    exit(main());
}

void Fault_Handler(void) {
    exit(3); /* a fault ends the emulation with exit status 3 instead of hanging it */
}

__attribute__((section(".isr_vector"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(&_estack), Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler, 0, 0, 0, 0, Fault_Handler, Fault_Handler, 0, Fault_Handler, Fault_Handler,
};
