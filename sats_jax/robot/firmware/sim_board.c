// The SATS crane board, simulated: the firmware's ELF on an ATmega328P under simavr, in real time.
//
//   make sim && make                                        # build/sim_board, build/uno/sats_crane.elf
//   build/sim_board build/uno/sats_crane.elf --trace pins.txt
//   sim_board: pty /dev/pts/7
//   $ socat -t 0 TCP-LISTEN:7341,bind=127.0.0.1,reuseaddr,fork,nodelay FILE:/dev/pts/7,b115200,raw,echo=0,hupcl=0
//
// UART0 is the board's serial port, on a pseudo-terminal whose name is printed on stdout (and linked from
// --link PATH), as /dev/ttyACM0 is for a real board; bridge it to TCP exactly as the sketch's header tells
// users to.  Bytes from the pty reach the UART as a wire delivers them: one 8N1 frame every 10 bit
// times at 115200 baud, however fast the host writes (a board's USB-serial chip paces a burst the same
// way).  One exception: simavr's UART takes 11 bit times per 8N1 byte (it counts a parity bit that 8N1
// has not), 7 % slower than the wire, so a long stream at the wire's rate fills its 64-byte input FIFO
// and simavr drops bytes that the chip would have received; while that FIFO is full (its XOFF), the
// next byte waits.  What the firmware does not read in time from its own 64-byte ring it still loses,
// as on the chip.  Bytes the UART sends go to the pty.  The pty is the harness's own, not
// simavr's uart_pty part: that part stops reading its pty for good after one failed read(), which a
// bridge closing its side of the pty causes (its read() returns -1 with EIO and the part takes -1 as a
// byte count), so a board behind `socat ... fork` went deaf after its first client left.  Here a failed
// read is waited out.
//
// The simulation is paced to the wall clock (sim time never runs ahead of real time), so millis(), the
// motions' durations and the watchdog are real milliseconds.
//
// --trace FILE writes one line per event on the traced pins, with the simulated time in microseconds:
//   P <name> <t_us> <width_us>     a servo pin's pulse ended (its high time)
//   L <name> <t_us> <level>        a level pin changed (the magnet)
// Default pins (the Uno sketch's): servos x=B1 (D9), z=B2 (D10), h=B3 (D11), r=D6, magnet mag=D7;
// --servo NAME=PORTBIT and --level NAME=PORTBIT replace them.
//
// SIGUSR1 resets the MCU (the reset button; a real Uno also resets when its port is opened with DTR
// dropping on close, which the documented bridge avoids with hupcl=0): the firmware starts again from
// setup() and bytes still waiting for the wire are dropped.  Stops on SIGINT/SIGTERM or when the
// firmware crashes; exits 0 after a signal.

#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"

#define BAUD 115200
#define MAX_PINS 8
#define RX_RING 8192

typedef struct {
  char name[16];
  char port;
  int bit;
  int servo;  // 1: log pulse widths; 0: log level changes
  int level;
  avr_cycle_count_t rise;
  struct sim_t* sim;
} pin_t;

typedef struct sim_t {
  avr_t* avr;
  int master;
  FILE* trace;
  pin_t pins[MAX_PINS];
  int npins;
  avr_irq_t* uart_in;
  avr_cycle_count_t cycles_per_byte;
  pthread_mutex_t lock;
  uint8_t ring[RX_RING];
  size_t head, tail;  // ring: bytes [tail, head) are waiting for the wire
  unsigned long dropped;
  int uart_full;  // simavr's UART input FIFO is full (XOFF until XON)
} sim_t;

static volatile sig_atomic_t g_stop = 0, g_reset = 0;

static void on_signal(int sig) {
  if (sig == SIGUSR1) {
    g_reset = 1;
  } else {
    g_stop = 1;
  }
}

static double sim_us(const sim_t* s) { return (double)s->avr->cycle * 1e6 / (double)s->avr->frequency; }

// UART0 sent a byte: to the pty (dropped when nobody drains it, as a UART with no listener loses it).
static void uart_out_hook(avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  sim_t* s = (sim_t*)param;
  uint8_t b = (uint8_t)value;
  if (write(s->master, &b, 1) < 0 && errno != EAGAIN && errno != EIO) perror("sim_board: write pty");
}

static void uart_xon_hook(avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  (void)value;
  ((sim_t*)param)->uart_full = 0;
}

static void uart_xoff_hook(avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  if (value) ((sim_t*)param)->uart_full = 1;
}

// One byte time has passed on the wire: the next waiting byte reaches the UART.
static avr_cycle_count_t wire_timer(avr_t* avr, avr_cycle_count_t when, void* param) {
  (void)avr;
  sim_t* s = (sim_t*)param;
  if (s->uart_full) return when + s->cycles_per_byte;
  int have = 0;
  uint8_t b = 0;
  pthread_mutex_lock(&s->lock);
  if (s->tail != s->head) {
    b = s->ring[s->tail];
    s->tail = (s->tail + 1) % RX_RING;
    have = 1;
  }
  pthread_mutex_unlock(&s->lock);
  if (have) avr_raise_irq(s->uart_in, b);
  return when + s->cycles_per_byte;
}

// Reads the pty into the ring.  EIO (no process has the other side open) is waited out.
static void* pty_reader(void* param) {
  sim_t* s = (sim_t*)param;
  uint8_t buf[512];
  while (!g_stop) {
    struct pollfd p = {s->master, POLLIN, 0};
    int r = poll(&p, 1, 20);
    if (r <= 0) continue;
    ssize_t n = read(s->master, buf, sizeof(buf));
    if (n <= 0) {  // EIO while the bridge has the pty closed; EAGAIN
      struct timespec ts = {0, 5 * 1000 * 1000};
      nanosleep(&ts, 0);
      continue;
    }
    pthread_mutex_lock(&s->lock);
    for (ssize_t i = 0; i < n; ++i) {
      size_t next = (s->head + 1) % RX_RING;
      if (next == s->tail) {  // the host sent faster than the wire for RX_RING bytes: a real wire has no
        ++s->dropped;         // buffer at all, so this only makes the sim kinder than the chip
        continue;
      }
      s->ring[s->head] = buf[i];
      s->head = next;
    }
    pthread_mutex_unlock(&s->lock);
  }
  return 0;
}

static void pin_hook(avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  pin_t* p = (pin_t*)param;
  sim_t* s = p->sim;
  int level = value ? 1 : 0;
  if (level == p->level) return;
  p->level = level;
  if (!s->trace) return;
  if (p->servo) {
    if (level) {
      p->rise = s->avr->cycle;
    } else if (p->rise) {
      double width = (double)(s->avr->cycle - p->rise) * 1e6 / (double)s->avr->frequency;
      fprintf(s->trace, "P %s %.0f %.2f\n", p->name, sim_us(s), width);
    }
  } else {
    fprintf(s->trace, "L %s %.0f %d\n", p->name, sim_us(s), level);
  }
}

static int add_pin(sim_t* s, const char* spec, int servo) {
  const char* eq = strchr(spec, '=');
  if (!eq || eq == spec || (size_t)(eq - spec) >= sizeof(s->pins[0].name) || strlen(eq) != 3 || eq[1] < 'A' ||
      eq[1] > 'L' || eq[2] < '0' || eq[2] > '7' || s->npins >= MAX_PINS) {
    fprintf(stderr, "sim_board: bad pin '%s': want NAME=PORTBIT, e.g. x=B1 (at most %d pins)\n", spec, MAX_PINS);
    return -1;
  }
  pin_t* p = &s->pins[s->npins++];
  memset(p, 0, sizeof(*p));
  memcpy(p->name, spec, (size_t)(eq - spec));
  p->port = eq[1];
  p->bit = eq[2] - '0';
  p->servo = servo;
  p->sim = s;
  return 0;
}

static double wall_us(const struct timespec* t0) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)(t.tv_sec - t0->tv_sec) * 1e6 + (double)(t.tv_nsec - t0->tv_nsec) / 1e3;
}

int main(int argc, char** argv) {
  static sim_t sim;
  sim_t* s = &sim;
  const char* elf = 0;
  const char* mcu = "atmega328p";
  const char* trace = 0;
  const char* link = 0;
  int custom_pins = 0;
  for (int i = 1; i < argc; ++i) {
    const char* a = argv[i];
    const char* v = i + 1 < argc ? argv[i + 1] : 0;
    if (!strcmp(a, "--mcu") && v) {
      mcu = v, ++i;
    } else if (!strcmp(a, "--trace") && v) {
      trace = v, ++i;
    } else if (!strcmp(a, "--link") && v) {
      link = v, ++i;
    } else if ((!strcmp(a, "--servo") || !strcmp(a, "--level")) && v) {
      if (!custom_pins) s->npins = 0, custom_pins = 1;
      if (add_pin(s, v, a[2] == 's') < 0) return 2;
      ++i;
    } else if (a[0] != '-' && !elf) {
      elf = a;
    } else {
      fprintf(stderr, "usage: sim_board FIRMWARE.elf [--mcu atmega328p] [--trace FILE] [--link PATH]"
                      " [--servo NAME=PORTBIT]... [--level NAME=PORTBIT]...\n");
      return 2;
    }
  }
  if (!elf) {
    fprintf(stderr, "sim_board: no firmware given (build it with `make`: build/uno/sats_crane.elf)\n");
    return 2;
  }
  if (!custom_pins) {
    const char* servos[] = {"x=B1", "z=B2", "h=B3", "r=D6"};
    for (int k = 0; k < 4; ++k) add_pin(s, servos[k], 1);
    add_pin(s, "mag=D7", 0);
  }

  elf_firmware_t fw;
  memset(&fw, 0, sizeof(fw));
  if (elf_read_firmware(elf, &fw) != 0) {
    fprintf(stderr, "sim_board: cannot read the ELF file %s\n", elf);
    return 1;
  }
  if (!fw.mmcu[0]) snprintf(fw.mmcu, sizeof(fw.mmcu), "%s", mcu);
  if (!fw.frequency) fw.frequency = 16000000;
  s->avr = avr_make_mcu_by_name(fw.mmcu);
  if (!s->avr) {
    fprintf(stderr, "sim_board: simavr does not know the MCU '%s'\n", fw.mmcu);
    return 1;
  }
  avr_init(s->avr);
  avr_load_firmware(s->avr, &fw);
  s->avr->log = LOG_WARNING;

  if (trace) {
    s->trace = fopen(trace, "w");
    if (!s->trace) {
      perror(trace);
      return 1;
    }
    setvbuf(s->trace, 0, _IOLBF, 0);
  }
  for (int k = 0; k < s->npins; ++k) {
    avr_irq_t* irq = avr_io_getirq(s->avr, AVR_IOCTL_IOPORT_GETIRQ(s->pins[k].port), s->pins[k].bit);
    if (!irq) {
      fprintf(stderr, "sim_board: %s has no port %c\n", fw.mmcu, s->pins[k].port);
      return 1;
    }
    avr_irq_register_notify(irq, pin_hook, &s->pins[k]);
  }

  int slave;
  char slavename[128];
  if (openpty(&s->master, &slave, slavename, 0, 0) < 0) {
    perror("sim_board: openpty");
    return 1;
  }
  struct termios tio;
  tcgetattr(s->master, &tio);
  cfmakeraw(&tio);
  tcsetattr(s->master, TCSANOW, &tio);
  fcntl(s->master, F_SETFL, fcntl(s->master, F_GETFL) | O_NONBLOCK);
  close(slave);  // the bridge opens it by name
  if (link) {
    unlink(link);
    if (symlink(slavename, link) != 0) perror("sim_board: symlink");
  }

  uint32_t flags = 0;
  avr_ioctl(s->avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~AVR_UART_FLAG_STDIO;
  avr_ioctl(s->avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  avr_irq_register_notify(avr_io_getirq(s->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_hook, s);
  s->uart_in = avr_io_getirq(s->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  avr_irq_register_notify(avr_io_getirq(s->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_hook, s);
  avr_irq_register_notify(avr_io_getirq(s->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_hook, s);
  s->cycles_per_byte = (avr_cycle_count_t)((fw.frequency * 10ULL + BAUD / 2) / BAUD);
  avr_cycle_timer_register(s->avr, s->cycles_per_byte, wire_timer, s);
  pthread_mutex_init(&s->lock, 0);
  pthread_t reader;
  pthread_create(&reader, 0, pty_reader, s);

  struct sigaction sa;
  memset(&sa, 0, sizeof(sa));
  sa.sa_handler = on_signal;
  sigaction(SIGINT, &sa, 0);
  sigaction(SIGTERM, &sa, 0);
  sigaction(SIGUSR1, &sa, 0);
  signal(SIGPIPE, SIG_IGN);

  printf("sim_board: pty %s\n", slavename);
  fflush(stdout);

  struct timespec t0;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  int state = cpu_Running;
  while (!g_stop) {
    if (g_reset) {
      g_reset = 0;
      avr_reset(s->avr);  // also clears the cycle timers: the wire's is set again
      pthread_mutex_lock(&s->lock);
      s->tail = s->head;
      pthread_mutex_unlock(&s->lock);
      avr_cycle_timer_register(s->avr, s->cycles_per_byte, wire_timer, s);
      fprintf(stderr, "sim_board: reset at %.0f us\n", sim_us(s));
    }
    for (int k = 0; k < 4000 && state != cpu_Done && state != cpu_Crashed; ++k) state = avr_run(s->avr);
    if (state == cpu_Done || state == cpu_Crashed) break;
    double ahead = sim_us(s) - wall_us(&t0);
    if (ahead > 1000.0) {
      struct timespec ts = {0, (long)(ahead * 1000.0)};
      nanosleep(&ts, 0);
    }
  }
  g_stop = 1;
  pthread_join(reader, 0);
  if (s->trace) fclose(s->trace);
  if (link) unlink(link);
  if (state == cpu_Crashed) {
    fprintf(stderr, "sim_board: the firmware crashed at %.0f us (pc 0x%04x)\n", sim_us(s), (unsigned)s->avr->pc);
    return 1;
  }
  return 0;
}
