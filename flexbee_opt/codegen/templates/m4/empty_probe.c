/* The size probe's baseline: the same start-up and a main that calls nothing. arm-none-eabi-size of
 * size_probe.elf minus this one is what the allocator adds to a firmware (its code, tables, static
 * workspace and the libm / soft-float routines it pulls in). */
volatile int probe_status;

int main(void) {
    probe_status = 0;
    return 0;
}
