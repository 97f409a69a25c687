/* The host <-> valve-board protocol: the format is defined once, in
 * softctl/hil/protocol.py (hil/protocol.py in the source tree); this is its C side. */
#ifndef SOFTCTL_PROTOCOL_H
#define SOFTCTL_PROTOCOL_H

#include <stdint.h>

#define MSG_HELLO 0x01
#define MSG_SETPOINTS 0x02
#define MSG_VENT 0x03
#define MSG_STATUS 0x04
#define MSG_SET_LIMIT 0x05
#define MSG_HELLO_REPLY 0x81
#define MSG_STATUS_REPLY 0x82

#define FAULT_WATCHDOG 0x01
#define FAULT_VENTED 0x02
#define FAULT_BAD_FRAME 0x04
#define FAULT_CLAMPED 0x08
#define FAULT_LIMIT_REFUSED 0x10

/* The set-point limit (uint16 of full supply pressure): every SETPOINTS value above it is
 * clamped to it. The board starts at SETPOINT_LIMIT_CEILING, a build option
 * (make CEILING=N); SET_LIMIT may lower it, or raise it back, within
 * [SETPOINT_LIMIT_MIN, SETPOINT_LIMIT_CEILING]: one PWM step (64 >> 6 = 1) up to the ceiling. */
#ifndef SETPOINT_LIMIT_CEILING
#define SETPOINT_LIMIT_CEILING 65535u
#endif
#define SETPOINT_LIMIT_MIN 64u

#define MAX_PAYLOAD 11
#define MAX_PACKET (3 + MAX_PAYLOAD + 2)
#define MAX_ENCODED (MAX_PACKET + 2)

typedef struct {
    uint8_t type;
    uint8_t seq;
    uint8_t length;
    uint8_t payload[MAX_PAYLOAD];
} frame_t;

uint16_t crc16_ccitt(const uint8_t *data, uint8_t n);
/* COBS-decode `n` bytes (no delimiter) and check length, crc and type: 1 if valid. */
uint8_t decode_frame(const uint8_t *encoded, uint8_t n, frame_t *out);
/* Encode a frame with its delimiter into `out` (MAX_ENCODED + 1 bytes); returns the length. */
uint8_t encode_frame(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t length, uint8_t *out);
/* The payload length a message type requires, or 0xFF for an unknown type. */
uint8_t payload_length(uint8_t type);
/* 1 if SET_LIMIT may set `requested` (SETPOINT_LIMIT_MIN..SETPOINT_LIMIT_CEILING), else 0. */
uint8_t limit_accepted(uint16_t requested);
/* Clamp each of the `n` set-points to `limit` in place; 1 if any was above it. */
uint8_t clamp_setpoints(uint16_t *setpoints, uint8_t n, uint16_t limit);
/* The build's ceiling (for the host-side tests). */
uint16_t setpoint_limit_ceiling(void);

#endif
