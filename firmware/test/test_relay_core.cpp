// Host tests of relay_core.h (g++ -std=c++17). With --decode it reads bytes on stdin and
// prints "CH v1 v2 ..." per valid CHANNELS frame and "GOOD n BAD m" at the end, for the
// Python side to check that both ends speak the same protocol.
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
  int c;
  while ((c = std::getchar()) != EOF) {
    if (p.feed((uint8_t)c) && p.type == relay::T_CHANNELS) {
      std::printf("CH");
      for (uint8_t i = 0; i + 1 < p.len; i += 2) std::printf(" %u", p.payload[i] | (p.payload[i + 1] << 8));
      std::printf("\n");
    }
  }
  std::printf("GOOD %u BAD %u\n", p.good, p.bad);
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
  std::printf("firmware: %d test groups, %d failed checks\n", tests, failures);
  return failures ? 1 : 0;
}
