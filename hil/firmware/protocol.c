/* C side of the protocol of softctl/hil/protocol.py: COBS framing, CRC-16/CCITT-FALSE. */
#include "protocol.h"

uint16_t crc16_ccitt(const uint8_t *data, uint8_t n) {
    uint16_t crc = 0xFFFF;
    for (uint8_t i = 0; i < n; i++) {
        crc ^= (uint16_t)data[i] << 8;
        for (uint8_t b = 0; b < 8; b++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

uint8_t payload_length(uint8_t type) {
    switch (type) {
    case MSG_HELLO: case MSG_VENT: case MSG_STATUS: return 0;
    case MSG_SETPOINTS: return 8;
    case MSG_SET_LIMIT: return 2;
    case MSG_HELLO_REPLY: return 8;
    case MSG_STATUS_REPLY: return 11;
    default: return 0xFF;
    }
}

uint8_t limit_accepted(uint16_t requested) {
    return requested >= SETPOINT_LIMIT_MIN && requested <= SETPOINT_LIMIT_CEILING;
}

uint8_t clamp_setpoints(uint16_t *setpoints, uint8_t n, uint16_t limit) {
    uint8_t clamped = 0;
    for (uint8_t i = 0; i < n; i++) {
        if (setpoints[i] > limit) {
            setpoints[i] = limit;
            clamped = 1;
        }
    }
    return clamped;
}

uint16_t setpoint_limit_ceiling(void) { return SETPOINT_LIMIT_CEILING; }

uint8_t decode_frame(const uint8_t *encoded, uint8_t n, frame_t *out) {
    uint8_t packet[MAX_PACKET];
    uint8_t length = 0, i = 0;
    if (n == 0 || n > MAX_ENCODED) return 0;
    while (i < n) {
        uint8_t code = encoded[i];
        if (code == 0) return 0;
        for (uint8_t k = 1; k < code; k++) {
            if ((uint16_t)i + k >= n || encoded[i + k] == 0 || length >= MAX_PACKET) return 0;
            packet[length++] = encoded[i + k];
        }
        i += code;
        if (code != 0xFF && i < n) {
            if (length >= MAX_PACKET) return 0;
            packet[length++] = 0;
        }
    }
    if (length < 5 || packet[2] != length - 5) return 0;
    uint16_t crc = (uint16_t)packet[length - 2] | ((uint16_t)packet[length - 1] << 8);
    if (crc != crc16_ccitt(packet, length - 2)) return 0;
    if (payload_length(packet[0]) != packet[2]) return 0;
    out->type = packet[0];
    out->seq = packet[1];
    out->length = packet[2];
    for (uint8_t k = 0; k < packet[2]; k++) out->payload[k] = packet[3 + k];
    return 1;
}

uint8_t encode_frame(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t length, uint8_t *out) {
    uint8_t packet[MAX_PACKET];
    uint8_t n = 0;
    packet[n++] = type;
    packet[n++] = seq;
    packet[n++] = length;
    for (uint8_t k = 0; k < length; k++) packet[n++] = payload[k];
    uint16_t crc = crc16_ccitt(packet, n);
    packet[n++] = (uint8_t)(crc & 0xFF);
    packet[n++] = (uint8_t)(crc >> 8);
    /* COBS: each block starts with the distance to the next zero */
    uint8_t o = 1, code_at = 0, code = 1;
    for (uint8_t k = 0; k < n; k++) {
        if (packet[k] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = packet[k];
            code++;
        }
    }
    out[code_at] = code;
    out[o++] = 0;   /* the delimiter */
    return o;
}
