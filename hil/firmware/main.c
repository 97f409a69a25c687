/* softctl valve-board firmware for the Arduino MEGA 2560 (ATmega2560, 16 MHz).
 *
 * Receives framed commands on USART0 (the board's USB serial, 115200 8N1) in
 * the format of softctl/hil/protocol.py, drives four proportional valves
 * (Camozzi K8P, one per chamber) by PWM, answers every valid frame with a
 * reply carrying its sequence number, and vents every chamber when no valid
 * command has arrived for WATCHDOG_MS or on a VENT command.
 *
 * Pin map (PWM, 10-bit, 15.6 kHz, an RC filter and a 0-10 V amplifier per
 * valve on the driver board):
 *   chamber I   -> D5 (PE3, OC3A)
 *   chamber II  -> D2 (PE4, OC3B)
 *   chamber III -> D3 (PE5, OC3C)
 *   chamber IV  -> D6 (PH3, OC4A)
 * Scaling: set-point s (uint16, 0..65535) -> duty = s >> 6 (0..1023), i.e.
 * 0 V (vented) .. 5 V at the pin, 0 .. 10 V at the valve, 0 .. full supply
 * pressure. Duty 0 is vented. At reset every pin is an input (low): vented.
 *
 * The AVR's own watchdog (wdt, 120 ms) resets the board if the main loop
 * ever stalls: a hung firmware vents too.
 *
 * Set-point limit: every SETPOINTS value is clamped to `limit` (protocol.h:
 * it starts at the build's SETPOINT_LIMIT_CEILING; SET_LIMIT changes it within
 * [SETPOINT_LIMIT_MIN, SETPOINT_LIMIT_CEILING], else it is refused and flagged
 * LIMIT_REFUSED); a clamp is flagged CLAMPED in the status until a SETPOINTS
 * within the limit. HELLO_REPLY reports the limit in force.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <stdint.h>

#include "protocol.h"

#define FW_MAJOR 1
#define FW_MINOR 1
#define FW_PATCH 0
#define CHAMBERS 4
#define WATCHDOG_MS 250
#define BAUD 115200UL
#define RX_SIZE 64

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint16_t ms_since_command;
static uint16_t setpoints[CHAMBERS];
static uint16_t limit = SETPOINT_LIMIT_CEILING;
static uint8_t faults;
static uint16_t rejected;

ISR(USART0_RX_vect) {
    uint8_t byte = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) % RX_SIZE);
    if (next != rx_tail) {        /* full: the byte is lost, the frame fails its crc */
        rx_buf[rx_head] = byte;
        rx_head = next;
    }
}

ISR(TIMER1_COMPA_vect) {          /* 1 kHz */
    if (ms_since_command < 0xFFFF) ms_since_command++;
}

static void uart_init(void) {
    UCSR0A = _BV(U2X0);
    uint16_t ubrr = (uint16_t)((F_CPU / (8UL * BAUD)) - 1);
    UBRR0H = (uint8_t)(ubrr >> 8);
    UBRR0L = (uint8_t)ubrr;
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
}

static void uart_write(const uint8_t *data, uint8_t n) {
    for (uint8_t i = 0; i < n; i++) {
        while (!(UCSR0A & _BV(UDRE0))) {}
        UDR0 = data[i];
    }
}

static void pwm_init(void) {
    /* Timer3 and Timer4: fast PWM, TOP = ICRn = 1023, no prescaler -> 15.6 kHz */
    DDRE |= _BV(PE3) | _BV(PE4) | _BV(PE5);
    DDRH |= _BV(PH3);
    TCCR3A = _BV(COM3A1) | _BV(COM3B1) | _BV(COM3C1) | _BV(WGM31);
    TCCR3B = _BV(WGM33) | _BV(WGM32) | _BV(CS30);
    ICR3 = 1023;
    TCCR4A = _BV(COM4A1) | _BV(WGM41);
    TCCR4B = _BV(WGM43) | _BV(WGM42) | _BV(CS40);
    ICR4 = 1023;
    /* Timer1: CTC at 1 kHz for the command watchdog */
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS11) | _BV(CS10);   /* /64 */
    OCR1A = (uint16_t)(F_CPU / 64 / 1000 - 1);
    TIMSK1 = _BV(OCIE1A);
}

static void apply(void) {
    OCR3A = setpoints[0] >> 6;
    OCR3B = setpoints[1] >> 6;
    OCR3C = setpoints[2] >> 6;
    OCR4A = setpoints[3] >> 6;
}

static void vent(uint8_t why) {
    for (uint8_t i = 0; i < CHAMBERS; i++) setpoints[i] = 0;
    apply();
    faults |= why;
}

static void reply_status(uint8_t seq) {
    uint8_t payload[11], out[MAX_ENCODED + 1];
    for (uint8_t i = 0; i < CHAMBERS; i++) {
        payload[2 * i] = (uint8_t)(setpoints[i] & 0xFF);
        payload[2 * i + 1] = (uint8_t)(setpoints[i] >> 8);
    }
    payload[8] = faults;
    payload[9] = (uint8_t)(rejected & 0xFF);
    payload[10] = (uint8_t)(rejected >> 8);
    uart_write(out, encode_frame(MSG_STATUS_REPLY, seq, payload, 11, out));
    faults &= (uint8_t)~(FAULT_BAD_FRAME | FAULT_LIMIT_REFUSED);
}

static void handle(const frame_t *f) {
    uint8_t out[MAX_ENCODED + 1];
    switch (f->type) {
    case MSG_HELLO: {
        uint8_t payload[8] = {FW_MAJOR, FW_MINOR, FW_PATCH, CHAMBERS,
                              (uint8_t)(WATCHDOG_MS & 0xFF), (uint8_t)(WATCHDOG_MS >> 8),
                              (uint8_t)(limit & 0xFF), (uint8_t)(limit >> 8)};
        uart_write(out, encode_frame(MSG_HELLO_REPLY, f->seq, payload, 8, out));
        return;
    }
    case MSG_SETPOINTS:
        for (uint8_t i = 0; i < CHAMBERS; i++)
            setpoints[i] = (uint16_t)f->payload[2 * i] | ((uint16_t)f->payload[2 * i + 1] << 8);
        if (clamp_setpoints(setpoints, CHAMBERS, limit)) faults |= FAULT_CLAMPED;
        else faults &= (uint8_t)~FAULT_CLAMPED;
        apply();
        faults &= (uint8_t)~(FAULT_WATCHDOG | FAULT_VENTED);
        break;
    case MSG_SET_LIMIT: {
        uint16_t requested = (uint16_t)f->payload[0] | ((uint16_t)f->payload[1] << 8);
        if (limit_accepted(requested)) {
            limit = requested;
            if (clamp_setpoints(setpoints, CHAMBERS, limit)) {   /* a lower limit applies now */
                faults |= FAULT_CLAMPED;
                apply();
            }
        } else {
            faults |= FAULT_LIMIT_REFUSED;
        }
        break;
    }
    case MSG_VENT:
        vent(FAULT_VENTED);
        break;
    case MSG_STATUS:
        break;
    default:
        return;   /* replies sent to the board are ignored */
    }
    reply_status(f->seq);
}

int main(void) {
    static uint8_t frame[MAX_ENCODED];
    uint8_t n = 0, overflow = 0;
    frame_t f;
    wdt_enable(WDTO_120MS);
    uart_init();
    pwm_init();
    vent(0);
    sei();
    for (;;) {
        wdt_reset();
        if (ms_since_command >= WATCHDOG_MS && !(faults & FAULT_WATCHDOG)) {
            uint8_t any = 0;
            for (uint8_t i = 0; i < CHAMBERS; i++) any |= setpoints[i] != 0;
            if (any) vent(FAULT_WATCHDOG);
        }
        while (rx_tail != rx_head) {
            uint8_t byte = rx_buf[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1) % RX_SIZE);
            if (byte != 0) {
                if (n < MAX_ENCODED) frame[n++] = byte; else overflow = 1;
                continue;
            }
            if (n == 0 && !overflow) continue;        /* idle delimiter */
            if (!overflow && decode_frame(frame, n, &f)) {
                cli();
                ms_since_command = 0;
                sei();
                handle(&f);
            } else {
                rejected++;
                faults |= FAULT_BAD_FRAME;
            }
            n = 0;
            overflow = 0;
        }
    }
}
