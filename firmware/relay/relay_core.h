// Relay core: frame parser, PPM schedule and failsafe, in plain C++ so that the host tests
// compile it with g++ and the Arduino sketch (relay.ino) includes the very same code.
// Protocol: see vpm_taichi/protocol.py (frame 0xA5 0x5A | type | seq | len | payload | CRC16).
#pragma once
#include <stddef.h>
#include <stdint.h>

namespace relay {

const uint8_t SYNC0 = 0xA5, SYNC1 = 0x5A;
const uint8_t MAX_PAYLOAD = 32;
const uint8_t T_CHANNELS = 0x01, T_PRESSURE = 0x81, T_STATUS = 0x82;
const uint8_t MAX_CHANNELS = 8;

// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF; "123456789" -> 0x29B1.
inline uint16_t crc16_update(uint16_t crc, uint8_t b) {
  crc ^= (uint16_t)b << 8;
  for (uint8_t i = 0; i < 8; ++i) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  return crc;
}
inline uint16_t crc16(const uint8_t* p, size_t n) {
  uint16_t crc = 0xFFFF;
  for (size_t i = 0; i < n; ++i) crc = crc16_update(crc, p[i]);
  return crc;
}

// Byte-at-a-time frame parser. feed() returns true when a valid frame is complete.
struct FrameParser {
  enum State { S0, S1, TYPE, SEQ, LEN, PAYLOAD, CRC0, CRC1 } state = S0;
  uint8_t type = 0, seq = 0, len = 0, pos = 0;
  uint8_t payload[MAX_PAYLOAD];
  uint16_t crc = 0, rx_crc = 0;
  uint16_t good = 0, bad = 0;

  bool feed(uint8_t b) {
    switch (state) {
      case S0: state = (b == SYNC0) ? S1 : S0; return false;
      case S1: state = (b == SYNC1) ? TYPE : (b == SYNC0 ? S1 : S0); return false;
      case TYPE: type = b; crc = crc16_update(0xFFFF, b); state = SEQ; return false;
      case SEQ: seq = b; crc = crc16_update(crc, b); state = LEN; return false;
      case LEN:
        if (b > MAX_PAYLOAD) { ++bad; state = (b == SYNC0) ? S1 : S0; return false; }
        len = b; pos = 0; crc = crc16_update(crc, b); state = len ? PAYLOAD : CRC0; return false;
      case PAYLOAD:
        payload[pos++] = b; crc = crc16_update(crc, b);
        if (pos == len) state = CRC0;
        return false;
      case CRC0: rx_crc = b; state = CRC1; return false;
      case CRC1:
        rx_crc |= (uint16_t)b << 8; state = S0;
        if (rx_crc == crc) { ++good; return true; }
        ++bad; return false;
    }
    return false;
  }
};

struct PpmConfig {
  uint8_t channels = 8;
  uint16_t frame_us = 22500;   // whole frame
  uint16_t separator_us = 300; // pulse between channels
  uint16_t min_us = 1000, max_us = 2000, neutral_us = 1500;
  bool inverted = false;       // idle level low instead of high
};

inline uint16_t clamp_us(const PpmConfig& c, uint16_t v) {
  return v < c.min_us ? c.min_us : (v > c.max_us ? c.max_us : v);
}

// One PPM frame as alternating segments starting with a separator: for each channel a
// separator at the active level, then the rest of the channel time at the idle level;
// a final separator; then the sync gap filling the frame. Returns the segment count.
// levels[i] is the output level of segment i (true = high).
inline uint8_t ppm_schedule(const PpmConfig& c, const uint16_t* ch, uint16_t* dur, bool* levels) {
  uint8_t n = 0;
  uint32_t used = 0;
  const bool active = c.inverted;  // separators are low on the usual (high-idle) signal
  for (uint8_t i = 0; i < c.channels; ++i) {
    uint16_t w = clamp_us(c, ch[i]);
    dur[n] = c.separator_us; levels[n++] = active;
    dur[n] = (uint16_t)(w - c.separator_us); levels[n++] = !active;
    used += w;
  }
  dur[n] = c.separator_us; levels[n++] = active;
  used += c.separator_us;
  dur[n] = (uint16_t)(c.frame_us > used ? c.frame_us - used : 0); levels[n++] = !active;
  return n;
}

// Channel values with the 100 ms failsafe: neutral until a valid CHANNELS frame, and again
// whenever none arrived for failsafe_ms.
struct Relay {
  PpmConfig ppm;
  FrameParser parser;
  uint16_t ch[MAX_CHANNELS];
  uint32_t last_valid_ms = 0;
  bool have_valid = false;
  uint16_t failsafe_ms = 100;

  Relay() { neutral(); }
  void neutral() { for (uint8_t i = 0; i < MAX_CHANNELS; ++i) ch[i] = ppm.neutral_us; }
  bool failsafe(uint32_t now_ms) const { return !have_valid || now_ms - last_valid_ms > failsafe_ms; }

  void on_byte(uint8_t b, uint32_t now_ms) {
    if (!parser.feed(b) || parser.type != T_CHANNELS) return;
    uint8_t n = parser.len / 2;
    if (n > MAX_CHANNELS) n = MAX_CHANNELS;
    for (uint8_t i = 0; i < n; ++i)
      ch[i] = clamp_us(ppm, (uint16_t)(parser.payload[2 * i] | (parser.payload[2 * i + 1] << 8)));
    last_valid_ms = now_ms;
    have_valid = true;
  }
  void tick(uint32_t now_ms) { if (failsafe(now_ms)) neutral(); }
};

// Encode a frame into out (needs 7 + len bytes); returns its length.
inline uint8_t encode(uint8_t type, uint8_t seq, const uint8_t* payload, uint8_t len, uint8_t* out) {
  out[0] = SYNC0; out[1] = SYNC1; out[2] = type; out[3] = seq; out[4] = len;
  for (uint8_t i = 0; i < len; ++i) out[5 + i] = payload[i];
  uint16_t crc = crc16(out + 2, 3 + len);
  out[5 + len] = (uint8_t)(crc & 0xFF); out[6 + len] = (uint8_t)(crc >> 8);
  return (uint8_t)(7 + len);
}

}  // namespace relay
