/* What a flight controller links: one call of flexbee_alloc on a demand the compiler cannot know.
 * Built without stdio or semihosting, so arm-none-eabi-size shows the allocator with libm and start-up. */
#include "flexbee_alloc.h"

#include <stddef.h>

volatile flexbee_real probe_wrench[6] = {0, 0, 11.76f, 0, 0, 0};
volatile flexbee_real probe_out;
volatile int probe_status;

int main(void) {
    flexbee_real wrench[6], forces[12], alpha[4], beta[4], omega[4], ropes[12], servo[12];
    int i;
    for (i = 0; i < 6; i++) wrench[i] = probe_wrench[i];
    probe_status = flexbee_alloc(wrench, NULL, forces, alpha, beta, omega, ropes);
    flexbee_alloc_servo(ropes, servo);
    probe_out = servo[0] + forces[0] + alpha[0] + beta[0] + omega[0];
    return 0;
}
