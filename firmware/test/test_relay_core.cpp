// Host tests of relay_core.h (g++ -std=c++17, also built with -fsanitize=address,undefined).
// With --decode it reads bytes on stdin and prints "F type seq hex-payload" per valid frame
// and, at the end, "GOOD n BAD m APPLIED k CH v1 ... v8" (k: frames a Relay fed the same
// bytes applied; then its channels), for the Python side to check that both ends speak the
// same protocol and that only frames with channels reach the servo.
#include <cstdio>
#include <cstring>
#include "../relay/relay_core.h"

static int failures = 0;
#define CHECK(c) do { if (!(c)) { std::printf("FAIL %s:%d %s\n", __FILE__, __LINE__, #c); ++failures; } } while (0)

static uint8_t frame_of(const uint16_t* ch, uint8_t n, uint8_t* out) {
  uint8_t pl[16];
  for (uint8_t i = 0; i < n; ++i) { pl[2 * i] = ch[i] & 0xFF; pl[2 * i + 1] = ch[i] >> 8; }
  return relay::encode(relay::T_CHANNELS, 7, pl, 2 * n, out);
}

int decode_stdin() {
  relay::FrameParser p;
  relay::Relay r;
  int c;
  while ((c = std::getchar()) != EOF) {
    r.on_byte((uint8_t)c, 0);
    for (bool got = p.feed((uint8_t)c); got; got = p.next()) {
      std::printf("F %u %u ", p.type, p.seq);
      for (uint8_t i = 0; i < p.len; ++i) std::printf("%02x", p.payload[i]);
      std::printf("\n");
    }
  }
  std::printf("GOOD %u BAD %u APPLIED %u CONFIGURED %u CH", p.good, p.bad, r.applied,
              r.configured);
  for (uint8_t i = 0; i < relay::MAX_CHANNELS; ++i) std::printf(" %u", r.ch[i]);
  std::printf("\n");
  return 0;
}

int main(int argc, char** argv) {
  if (argc > 1 && std::strcmp(argv[1], "--decode") == 0) return decode_stdin();
  int tests = 0;
  // CRC reference value of CRC-16/CCITT-FALSE.
  ++tests; CHECK(relay::crc16((const uint8_t*)"123456789", 9) == 0x29B1);
  // A valid frame after garbage is decoded; its values land in the channels.
  {
    ++tests;
    relay::Relay r;
    uint16_t ch[8] = {1100, 1900, 1500, 1200, 1300, 1400, 1600, 1700};
    uint8_t buf[64]; uint8_t n = frame_of(ch, 8, buf);
    const uint8_t junk[] = {0x00, 0xA5, 0x13, 0x5A, 0xFF};
    for (uint8_t b : junk) r.on_byte(b, 0);
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 10);
    CHECK(r.parser.good == 1);
    CHECK(r.ch[0] == 1100 && r.ch[1] == 1900 && r.ch[7] == 1700);
    CHECK(!r.failsafe(50));
    // Corrupted frame: dropped and counted, the values stay.
    uint16_t ch2[8] = {1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000};
    n = frame_of(ch2, 8, buf); buf[6] ^= 0x40;
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 20);
    CHECK(r.parser.bad == 1 && r.ch[0] == 1100);
    // Out-of-range pulses are clamped to [min, max].
    uint16_t ch3[2] = {500, 2600};
    n = frame_of(ch3, 2, buf);
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 30);
    CHECK(r.ch[0] == 1000 && r.ch[1] == 2000);
    // Failsafe: neutral 100 ms after the last valid frame, not before.
    r.tick(129); CHECK(r.ch[1] == 2000);
    r.tick(131); CHECK(r.ch[1] == 1500 && r.ch[0] == 1500 && r.failsafe(131));
  }
  // Rescan: a truncated frame followed by a whole one; the whole one is found inside the
  // bytes the truncated one claimed.
  {
    ++tests;
    relay::Relay r;
    uint16_t ch[2] = {1234, 1750};
    uint8_t buf[64]; uint8_t n = frame_of(ch, 2, buf);
    const uint8_t cut[] = {0xA5, 0x5A, relay::T_CHANNELS, 1, 16, 0xDC, 0x05};  // claims 16 bytes
    for (uint8_t b : cut) r.on_byte(b, 0);
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 0);
    const uint8_t pad[16] = {0};  // the truncated frame's CRC fails once 23 bytes are in
    for (uint8_t b : pad) r.on_byte(b, 0);
    CHECK(r.parser.bad == 1 && r.parser.good == 1 && r.applied == 1);
    CHECK(r.ch[0] == 1234 && r.ch[1] == 1750);
  }
  // A CRC-valid CHANNELS frame without channels (or with an odd length) is not applied and
  // does not refresh the failsafe.
  {
    ++tests;
    relay::Relay r;
    uint16_t ch[1] = {1900};
    uint8_t buf[64]; uint8_t n = frame_of(ch, 1, buf);
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 0);
    CHECK(r.ch[0] == 1900 && !r.failsafe(50));
    uint8_t odd[1] = {0x10};
    n = relay::encode(relay::T_CHANNELS, 1, nullptr, 0, buf);
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 90);
    n = relay::encode(relay::T_CHANNELS, 2, odd, 1, buf);
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 90);
    CHECK(r.parser.good == 3 && r.applied == 1);
    CHECK(r.failsafe(120));  // 100 ms after the frame at t = 0, not after the empty ones
    r.tick(120); CHECK(r.ch[0] == 1500);
  }
  // Neutral from power-up until the first valid frame.
  { ++tests; relay::Relay r; r.tick(5); CHECK(r.failsafe(5) && r.ch[2] == 1500); }
  // PPM schedule: 8 channels + final separator + sync gap fill 22.5 ms; each channel's
  // time is its pulse width; separators are 300 µs at the active level.
  {
    ++tests;
    relay::PpmConfig c;
    uint16_t ch[8] = {1000, 2000, 1500, 1234, 1800, 1100, 1900, 1500};
    uint16_t dur[18]; bool lev[18];
    uint8_t n = relay::ppm_schedule(c, ch, dur, lev);
    CHECK(n == 18);
    uint32_t total = 0;
    for (uint8_t i = 0; i < n; ++i) total += dur[i];
    CHECK(total == 22500);
    for (uint8_t i = 0; i < 8; ++i) {
      CHECK(dur[2 * i] == 300 && lev[2 * i] == false && lev[2 * i + 1] == true);
      CHECK(dur[2 * i] + dur[2 * i + 1] == ch[i]);
    }
    CHECK(dur[16] == 300 && dur[17] >= 4000);  // sync gap long enough to be recognised
    c.inverted = true;
    relay::ppm_schedule(c, ch, dur, lev);
    CHECK(lev[0] == true && lev[1] == false);
    // Fewer channels: the gap grows, the frame length holds.
    c.channels = 4; n = relay::ppm_schedule(c, ch, dur, lev);
    total = 0; for (uint8_t i = 0; i < n; ++i) total += dur[i];
    CHECK(n == 10 && total == 22500);
  }
  // CONFIG: the failsafe holds the PC's trimmed neutral and the clamp is its calibration's;
  // a CONFIG out of order or past the PPM range is ignored.
  {
    ++tests;
    relay::Relay r;
    uint8_t buf[64];
    CHECK(r.status_flags(0) == 1);  // failsafe, not configured
    const uint8_t cfg[6] = {0x18, 0x06, 0x4c, 0x04, 0x08, 0x07};  // 1560, 1100, 1800
    uint8_t n = relay::encode(relay::T_CONFIG, 1, cfg, 6, buf);
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 0);
    CHECK(r.configured == 1 && r.ch[1] == 1560 && r.ch[5] == 1560);
    CHECK(r.status_flags(0) == 3);  // failsafe (no CHANNELS yet), configured
    uint16_t ch[2] = {900, 1900};
    n = frame_of(ch, 2, buf);
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 10);
    CHECK(r.ch[0] == 1100 && r.ch[1] == 1800);
    CHECK(r.status_flags(20) == 2);  // commanded, configured
    r.tick(200);  // no frame for 190 ms: the trimmed neutral, not 1500
    CHECK(r.failsafe(200) && r.ch[1] == 1560);
    const uint8_t wide[6] = {0xdc, 0x05, 0xf4, 0x01, 0xc4, 0x09};  // 1500, 500, 2500
    n = relay::encode(relay::T_CONFIG, 2, wide, 6, buf);
    for (uint8_t i = 0; i < n; ++i) r.on_byte(buf[i], 210);
    CHECK(r.configured == 1 && r.ppm.min_us == 1100 && r.ch[1] == 1560);
    relay::Relay fresh;  // a refused CONFIG alone: STATUS does not say configured
    n = relay::encode(relay::T_CONFIG, 3, wide, 6, buf);
    for (uint8_t i = 0; i < n; ++i) fresh.on_byte(buf[i], 0);
    CHECK(fresh.configured == 0 && fresh.status_flags(0) == 1);
  }
  std::printf("firmware: %d test groups, %d failed checks\n", tests, failures);
  return failures ? 1 : 0;
}
