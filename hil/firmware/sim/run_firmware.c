/* Run the valve-board firmware in simavr, in real time, with USART0 on a pseudo-terminal.
 *
 *   run_firmware build/firmware.elf      -> prints the pty's path, then runs until killed
 *
 * The Python driver then opens that path like the board's /dev/ttyACM0
 * (tests/test_firmware_simavr.py). Built by `make sim` (libsimavr-dev).
 */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include <unistd.h>

#include "sim_avr.h"
#include "sim_elf.h"
#include "uart_pty.h"

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: %s firmware.elf\n", argv[0]);
        return 2;
    }
    elf_firmware_t firmware = {{0}};
    if (elf_read_firmware(argv[1], &firmware) != 0) {
        fprintf(stderr, "cannot read %s\n", argv[1]);
        return 1;
    }
    avr_t *avr = avr_make_mcu_by_name("atmega2560");
    if (!avr) return 1;
    avr_init(avr);
    avr->frequency = 16000000;
    avr_load_firmware(avr, &firmware);
    static uart_pty_t pty;
    uart_pty_init(avr, &pty);
    uart_pty_connect(&pty, '0');
    printf("%s\n", pty.pty.slavename);
    fflush(stdout);
    /* real time: every simulated millisecond, wait for the wall clock to catch up */
    double start = now();
    uint64_t next_check = 16000;
    for (;;) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "simavr: the firmware stopped (state %d)\n", state);
            return 1;
        }
        if (avr->cycle >= next_check) {
            next_check += 16000;
            double ahead = (double)avr->cycle / avr->frequency - (now() - start);
            if (ahead > 0.0005) usleep((useconds_t)(ahead * 1e6));
        }
    }
}
