// Relay core: frame parser, PPM schedule and failsafe, in plain C++ so that the host tests
// compile it with g++ and the Arduino sketch (relay.ino) includes the very same code.
// Protocol: see vpm_taichi/protocol.py (frame 0xA5 0x5A | type | seq | len | payload | CRC16).
#pragma once
#include <stddef.h>
#include <stdint.h>

namespace relay {

const uint8_t SYNC0 = 0xA5, SYNC1 = 0x5A;
const uint8_t MAX_PAYLOAD = 32;
const uint8_t T_CHANNELS = 0x01, T_CONFIG = 0x02, T_PRESSURE = 0x81, T_STATUS = 0x82;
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

// Frame parser, byte at a time, with the same rescan as the Python decoder: after a bad
// frame (length over MAX_PAYLOAD or a CRC mismatch) it drops only the two sync bytes and
// searches again in the bytes it already holds, so a frame that began inside the bad one's
// bytes is not lost. push() takes a byte; next() returns true while a whole valid frame can
// be taken (type, seq, len, payload then hold it). One byte can complete several frames
// after a rescan, hence the loop: `for (bool f = p.feed(b); f; f = p.next()) use(p);`.
struct FrameParser {
  static const uint8_t CAP = 7 + MAX_PAYLOAD;
  uint8_t buf[CAP];
  uint8_t n = 0;
  uint8_t type = 0, seq = 0, len = 0;
  uint8_t payload[MAX_PAYLOAD];
  uint16_t good = 0, bad = 0;

  void drop(uint8_t k) {
    for (uint8_t i = k; i < n; ++i) buf[i - k] = buf[i];
    n = (uint8_t)(n - k);
  }
  // buf cannot overflow: a candidate frame is complete (good or bad) at 7 + len <= CAP
  // bytes, and feed() runs next() after each push, so at most CAP - 1 bytes wait between.
  void push(uint8_t b) {
    if (n == CAP) drop(1);  // unreachable by the argument above; keeps memory safe anyway
    buf[n++] = b;
  }
  bool next() {
    while (true) {
      uint8_t i = 0;  // the first SYNC0 SYNC1 pair (a lone SYNC0 at the end is kept)
      while (i < n && !(buf[i] == SYNC0 && (i + 1 == n || buf[i + 1] == SYNC1))) ++i;
      drop(i);
      if (n < 5) return false;
      uint8_t l = buf[4];
      if (l > MAX_PAYLOAD) { ++bad; drop(2); continue; }
      if (n < 7 + l) return false;
      uint16_t rx = (uint16_t)(buf[5 + l] | (buf[6 + l] << 8));
      if (rx != crc16(buf + 2, 3 + l)) { ++bad; drop(2); continue; }
      type = buf[2]; seq = buf[3]; len = l;
      for (uint8_t k = 0; k < l; ++k) payload[k] = buf[5 + k];
      drop((uint8_t)(7 + l));
      ++good;
      return true;
    }
  }
  bool feed(uint8_t b) { push(b); return next(); }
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

  uint16_t applied = 0;  // CHANNELS frames that set the channels (and fed the failsafe)

  void on_byte(uint8_t b, uint32_t now_ms) {
    for (bool got = parser.feed(b); got; got = parser.next()) on_frame(now_ms);
  }
  uint16_t configured = 0;  // CONFIG frames taken

  // CONFIG (3 x uint16: neutral, min, max [us]) sets the failsafe's neutral and the clamp
  // to the PC's calibration, if 1000 <= min <= neutral <= max <= 2000 (a PPM frame of
  // 22.5 ms keeps its sync gap); it feeds no failsafe.
  void on_config(uint32_t now_ms) {
    if (parser.len != 6) return;
    uint16_t v[3];
    for (uint8_t i = 0; i < 3; ++i)
      v[i] = (uint16_t)(parser.payload[2 * i] | (parser.payload[2 * i + 1] << 8));
    if (!(1000 <= v[1] && v[1] <= v[0] && v[0] <= v[2] && v[2] <= 2000)) return;
    ppm.neutral_us = v[0]; ppm.min_us = v[1]; ppm.max_us = v[2];
    ++configured;
    if (failsafe(now_ms)) neutral();
  }
  // Only a CHANNELS frame that carries channels (an even length >= 2) refreshes the
  // failsafe: an empty or odd one would otherwise hold the last deflection forever.
  void on_frame(uint32_t now_ms) {
    if (parser.type == T_CONFIG) { on_config(now_ms); return; }
    if (parser.type != T_CHANNELS || parser.len < 2 || parser.len % 2) return;
    uint8_t n = parser.len / 2;
    if (n > MAX_CHANNELS) n = MAX_CHANNELS;
    for (uint8_t i = 0; i < n; ++i)
      ch[i] = clamp_us(ppm, (uint16_t)(parser.payload[2 * i] | (parser.payload[2 * i + 1] << 8)));
    last_valid_ms = now_ms;
    have_valid = true;
    ++applied;
  }
  void tick(uint32_t now_ms) { if (failsafe(now_ms)) neutral(); }
  // STATUS flags: bit 0 failsafe, bit 1 a CONFIG taken since boot (the PC arms only then).
  uint8_t status_flags(uint32_t now_ms) const {
    return (uint8_t)((failsafe(now_ms) ? 1 : 0) | (configured ? 2 : 0));
  }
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
