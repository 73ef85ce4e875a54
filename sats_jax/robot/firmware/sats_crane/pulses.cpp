// SATS crane firmware: servo pulses from Timer1 (see pulses.h).  AVR only: the
// host build of the tests compiles protocol.cpp alone.

#if defined(__AVR__)

#include "pulses.h"

#include <Arduino.h>
#include <avr/interrupt.h>

namespace {

const uint16_t kTicksPerUs = F_CPU / 8000000UL;  // prescaler 8
const uint16_t kFrameTicks = pulses::kFrameUs * kTicksPerUs;

struct Channel {
  volatile uint8_t* port;
  uint8_t mask;
  uint16_t ticks;
};

Channel g_channel[pulses::kMaxChannels];
uint8_t g_count = 0;
int8_t g_current = -1;  // the channel whose pulse is high, or -1 between frames
uint16_t g_frame_start;  // when the frame's first pulse began (Timer1 ticks)

}  // namespace

// Lowers the current channel's pin and raises the next one's, back to back, then sets the next compare
// one pulse width after this one fired (OCR1A, not TCNT1: the handler's latency is the same at both
// edges of a pulse and cancels).  After the last channel, waits for the end of the 20 ms frame.  Timer1
// runs free; the 16-bit sums wrap with it.
ISR(TIMER1_COMPA_vect) {
  uint16_t at = OCR1A;
  int8_t c = g_current;
  int8_t next = static_cast<int8_t>(c + 1);
  if (c >= 0) {
    *g_channel[c].port &= static_cast<uint8_t>(~g_channel[c].mask);
  } else {
    g_frame_start = at;
  }
  if (next < static_cast<int8_t>(g_count)) {
    *g_channel[next].port |= g_channel[next].mask;
    OCR1A = at + g_channel[next].ticks;
    g_current = next;
  } else {
    OCR1A = g_frame_start + kFrameTicks;
    g_current = -1;
  }
}

namespace pulses {

void attach(uint8_t channel, uint8_t pin, uint16_t us) {
  if (channel >= kMaxChannels) return;
  pinMode(pin, OUTPUT);
  digitalWrite(pin, LOW);
  g_channel[channel].port = portOutputRegister(digitalPinToPort(pin));
  g_channel[channel].mask = digitalPinToBitMask(pin);
  g_channel[channel].ticks = us * kTicksPerUs;
  if (channel >= g_count) g_count = channel + 1;
}

void begin() {
  uint8_t sreg = SREG;
  cli();
  TCCR1A = 0;
  TCCR1B = _BV(CS11);  // normal mode, clk/8
  OCR1A = TCNT1 + 100;
  TIFR1 = _BV(OCF1A);  // a pending compare from before is dropped
  TIMSK1 |= _BV(OCIE1A);
  SREG = sreg;
}

void write_us(uint8_t channel, uint16_t us) {
  if (channel >= g_count) return;
  uint16_t ticks = us * kTicksPerUs;
  uint8_t sreg = SREG;
  cli();  // a 16-bit store the handler must not see half-done
  g_channel[channel].ticks = ticks;
  SREG = sreg;
}

}  // namespace pulses

#endif  // __AVR__
