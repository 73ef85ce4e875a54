// SATS crane firmware: servo pulses from Timer1, with nothing outside the Arduino core.
//
// Hobby servos take a 1-2 ms high pulse every 20 ms.  One compare interrupt
// of the 16-bit Timer1 (prescaler 8: 0.5 us a tick at 16 MHz) walks the
// channels in turn, raising a channel's pin and lowering it one pulse width
// later, then waits for the end of the 20 ms frame, as the Servo library does
// (which the Arduino AVR core does not ship).  Any digital pin can carry a
// channel.  Timer1 exists on the Uno (ATmega328P) and the Mega 2560 alike;
// millis() stays on Timer0.

#ifndef SATS_CRANE_PULSES_H_
#define SATS_CRANE_PULSES_H_

#include <stdint.h>

namespace pulses {

const uint8_t kMaxChannels = 4;
const uint16_t kFrameUs = 20000;

// Channel `channel` on `pin`, starting at `us`; channels 0..n-1, each once, before begin().
void attach(uint8_t channel, uint8_t pin, uint16_t us);
// Starts Timer1.
void begin();
// The channel's pulse width from the next frame on.
void write_us(uint8_t channel, uint16_t us);

}  // namespace pulses

#endif  // SATS_CRANE_PULSES_H_
