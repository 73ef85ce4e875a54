// SATS crane firmware, host build: runs the sketch's Controller on a counted clock.
//
// Lives outside the sketch folder so the Arduino IDE does not compile it.
// Build and run (tests/test_robot_firmware.py does this):
//
//   g++ -std=c++11 -O1 -Wall -Wextra -o host_driver host_driver.cpp sats_crane/protocol.cpp
//   ./host_driver [dof=3] [watchdog_ms=3000] [token] < script > replies
//
// The script has one record a line, the same as controller.run_script reads:
//   >REQUEST   feed "REQUEST\n" byte by byte, then tick at the same time
//   @N         N ticks of 1 ms
//   @settle    1 ms ticks until no motion is running
//   @stuck AX  servos AX (letters of xzhr, possibly none) stuck from now on
// Every reply line goes to stdout.

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "sats_crane/protocol.h"

namespace {

void emit_stdout(void*, const char* line) {
  fputs(line, stdout);
  fputc('\n', stdout);
}

}  // namespace

int main(int argc, char** argv) {
  sats::Config config;
  config.dof = static_cast<uint8_t>(argc > 1 ? atoi(argv[1]) : 3);
  config.watchdog_ms = static_cast<uint32_t>(argc > 2 ? strtoul(argv[2], 0, 10) : 3000);
  config.token = argc > 3 ? argv[3] : "";
  config.name = "sats-crane";
  sats::Controller ctl;
  ctl.begin(config, emit_stdout, 0);
  uint32_t now = 0;
  int c;
  while ((c = getchar()) != EOF) {
    if (c == '>') {
      while ((c = getchar()) != EOF) {
        ctl.feed(static_cast<uint8_t>(c), now);
        if (c == '\n') break;
      }
      ctl.tick(now);
      continue;
    }
    char directive[64];
    size_t n = 0;
    while (c != EOF && c != '\n') {
      if (n + 1 < sizeof(directive)) directive[n++] = static_cast<char>(c);
      c = getchar();
    }
    directive[n] = 0;
    if (directive[0] != '@') continue;
    if (strcmp(directive, "@settle") == 0) {
      for (long i = 0; i < 1000000L && ctl.busy(); ++i) ctl.tick(++now);
    } else if (strncmp(directive, "@stuck", 6) == 0) {
      static const char kAxes[] = "xzhr";
      uint8_t mask = 0;
      for (const char* p = directive + 6; *p; ++p) {
        const char* hit = *p == ' ' ? 0 : strchr(kAxes, *p);
        if (hit) mask = static_cast<uint8_t>(mask | (1 << (hit - kAxes)));
      }
      ctl.set_stuck(mask);
    } else {
      long ticks = atol(directive + 1);
      for (long i = 0; i < ticks; ++i) ctl.tick(++now);
    }
  }
  return 0;
}
