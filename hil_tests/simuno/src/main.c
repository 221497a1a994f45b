/* main.c - alfs-simuno: the ALFS board (Arduino Uno + two HX711 on load cells) simulated on libsimavr.
 *
 * Loads the firmware ELF into an ATmega328P at 16 MHz, wires two HX711 models (hx711.c) to the pins of
 * the contract (D2/INT0 <- DOUT#0, D3/INT1 <- DOUT#1, D4 -> SCK#0, D5 -> SCK#1), puts UART0 on a pty
 * (uart_pty.c) and serves a control socket (control.c). Prints "SIMUNO READY pty=... control=..." on
 * stdout once running and "SIMUNO STATS {json}" at the end (SIGTERM, SIGINT, `quit`, --duration-s, or the
 * firmware stopping). Usage: alfs-simuno --help. Documented in docs/simulator.md. */
#include <errno.h>
#include <math.h>
#include <getopt.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_core.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_eeprom.h>
#include "control.h"
#include "hx711.h"
#include "loadcell.h"
#include "m328p_regs.h"
#include "uart_pty.h"

#define POLL_US 1000          /* control, pty and pacing every 1 ms of simulated time */
#define F_CPU_HZ 16000000u

typedef struct sim {
	avr_t *avr;
	hx711_t chip[2];
	dout_port_t port_d;
	loadcell_model_t model;
	force_source_t force;
	uart_pty_t uart;
	control_t control;
	FILE *truth;
	int realtime;
	int held;                 /* --hold: wait at reset for the `run` command */
	int profile_from_open;    /* --profile-from-open: the profile restarts whenever a host opens the port */
	uint64_t profile_opens;   /* host opens the profile has been restarted for */
	double duration_s;
	uint64_t sleep_cycles;    /* cycles the core spent in a sleep mode */
	uint64_t sleeps;
	struct timespec wall_start;
	volatile int stop;
	const char *stop_reason;
	const char *stats_out;
	pid_t parent;             /* the process that started us: when it is gone, so are we */
	uint16_t t0_ovf_addr;     /* data address of the Arduino core's timer0_overflow_count */
	uint64_t micros_shift_us; /* --micros-start-us: added to the firmware's micros() at main() */
	uint32_t main_addr;       /* flash byte address of main() */
	unsigned polls;
	int clear_mcusr;          /* --clear-mcusr: zero MCUSR at every reset, as the Uno's optiboot does */
	uint64_t stall_until;     /* `stall MS`: the main loop spins (interrupts served) until this cycle */
	uint64_t stalled_cycles;
	uint64_t resets;          /* resets after the first start (watchdog) */
	uint64_t wdt_interrupts;  /* watchdog interrupts served */
	uint64_t last_wdr_cycle;  /* last WDR instruction executed */
	uint64_t wdt_reset_at;    /* pending second timeout after a watchdog interrupt, 0 = none */
	const char *eeprom_path;  /* --eeprom: EEPROM image loaded at start, saved at the end */
	double vcc_v;             /* supply: AVCC = VCC, read by the firmware's bandgap measurement */
} sim_t;

static volatile sig_atomic_t g_signal;

static void on_signal(int sig)
{
	g_signal = sig;
}

static void die(const char *fmt, const char *a, const char *b)
{
	fprintf(stderr, "alfs-simuno: error: ");
	fprintf(stderr, fmt, a, b);
	fprintf(stderr, "\n");
	exit(2);
}

static double now_wall_s(const sim_t *s)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (t.tv_sec - s->wall_start.tv_sec) + (t.tv_nsec - s->wall_start.tv_nsec) * 1e-9;
}

static uint64_t sim_time_us(const sim_t *s)
{
	return s->avr->cycle / (s->avr->frequency / 1000000);
}

/* JSON of every counter; the wrapper's stats() returns it as a dict. */
static void stats_json(const sim_t *s, char *out, size_t len)
{
	const avr_t *avr = s->avr;
	uint64_t total = avr->cycle;
	uint64_t sleep = s->sleep_cycles > total ? total : s->sleep_cycles;
	double cpus = avr->frequency / 1e6;
	int n = snprintf(out, len,
			"{\"sim_time_us\":%llu,\"total_cycles\":%llu,\"sleep_cycles\":%llu,\"busy_cycles\":%llu,"
			"\"sleeps\":%llu,\"wall_s\":%.3f,\"frequency_hz\":%u,\"cpu_state\":%d,"
			"\"vcc_mv\":%u,\"resets\":%llu,\"wdt_interrupts\":%llu,\"stalled_cycles\":%llu,"
			"\"uart\":{\"tx_bytes\":%llu,\"rx_bytes\":%llu,\"tx_dropped\":%llu,\"rx_dropped\":%llu,"
			"\"cycles_per_byte\":%llu,\"link_up\":%d,\"link_drops\":%llu,\"lost_bytes\":%llu,"
			"\"host_open\":%d,\"host_opens\":%llu,\"no_host_bytes\":%llu,\"last_open_us\":%llu},\"chips\":[",
			(unsigned long long)sim_time_us(s), (unsigned long long)total,
			(unsigned long long)sleep, (unsigned long long)(total - sleep),
			(unsigned long long)s->sleeps, now_wall_s(s), avr->frequency, avr->state,
			avr->avcc, (unsigned long long)s->resets, (unsigned long long)s->wdt_interrupts,
			(unsigned long long)s->stalled_cycles,
			(unsigned long long)s->uart.tx_bytes, (unsigned long long)s->uart.rx_bytes,
			(unsigned long long)s->uart.tx_dropped, (unsigned long long)s->uart.rx_dropped,
			(unsigned long long)s->uart.cycles_per_byte, !s->uart.down,
			(unsigned long long)s->uart.link_drops, (unsigned long long)s->uart.lost_bytes,
			s->uart.host_open, (unsigned long long)s->uart.host_opens,
			(unsigned long long)s->uart.no_host_bytes,
			(unsigned long long)(s->uart.last_open_cycle / (avr->frequency / 1000000)));
	for (int i = 0; i < 2 && n > 0 && (size_t)n < len; i++) {
		const hx711_t *h = &s->chip[i];
		const hx711_stats_t *st = &h->stats;
		n += snprintf(out + n, len - n,
				"%s{\"chip\":%d,\"rate_hz\":%.6f,\"dead\":%d,\"powered\":%d,\"gain\":%d,"
				"\"fault\":\"%s\",\"dout_pin\":%d,"
				"\"samples_produced\":%llu,\"clocked_out\":%llu,\"overwritten\":%llu,"
				"\"sck_high_violations\":%llu,\"worst_sck_high_us\":%.4f,\"worst_sck_high_cycles\":%llu,"
				"\"straddled_reads\":%llu,\"power_downs\":%llu,\"clocks_while_dout_high\":%llu,"
				"\"incomplete_reads\":%llu,\"extra_pulses\":%llu,\"unsettled_conversions\":%llu,"
				"\"sck_pulses\":%llu}",
				i ? "," : "", i, h->rate_hz, h->dead, h->powered, h->gain_cur,
				hx711_fault_names[h->fault], hx711_pin_level(h),
				(unsigned long long)st->conversions, (unsigned long long)st->clocked_out,
				(unsigned long long)st->overwritten, (unsigned long long)st->sck_high_violations,
				st->worst_sck_high_cycles / cpus, (unsigned long long)st->worst_sck_high_cycles,
				(unsigned long long)st->straddled_reads, (unsigned long long)st->power_downs,
				(unsigned long long)st->clocks_while_dout_high,
				(unsigned long long)st->incomplete_reads, (unsigned long long)st->extra_pulses,
				(unsigned long long)st->unsettled_conversions, (unsigned long long)st->sck_pulses);
	}
	if (n > 0 && (size_t)n < len)
		snprintf(out + n, len - n, "]}");
}

static int parse_chip(const char *tok, int *chip)
{
	if (!tok || (strcmp(tok, "0") && strcmp(tok, "1")))
		return -1;
	*chip = tok[0] - '0';
	return 0;
}

static int parse_fault(const char *tok, hx711_fault_t *f)
{
	for (int i = 0; i < HX711_FAULT_COUNT; i++)
		if (!strcmp(tok, hx711_fault_names[i])) {
			*f = (hx711_fault_t)i;
			return 0;
		}
	return -1;
}

static void set_vcc(sim_t *s, double v)
{
	s->vcc_v = v;
	s->avr->vcc = s->avr->avcc = (uint32_t)lround(v * 1000.0);
}

static void handle_command(void *ctx, const char *line, char *reply, size_t len)
{
	sim_t *s = ctx;
	char cmd[32] = "", a[64] = "", b[64] = "", extra[8] = "";
	int n = sscanf(line, "%31s %63s %63s %7s", cmd, a, b, extra);
	unsigned long long t = (unsigned long long)sim_time_us(s);
	char *end;
	if (n <= 0) {
		snprintf(reply, len, "error empty command (expected force|dead|rate|time|stats|quit)");
	} else if (!strcmp(cmd, "force") && n == 3) {
		double ft = strtod(a, &end);
		if (*end) goto bad;
		double fr = strtod(b, &end);
		if (*end) goto bad;
		s->force.live_force_n[0] = ft;
		s->force.live_force_n[1] = fr;
		s->force.use_profile = 0;
		snprintf(reply, len, "ok t_us=%llu", t);
	} else if (!strcmp(cmd, "dead") && n == 3) {
		int chip;
		if (parse_chip(a, &chip) || (strcmp(b, "0") && strcmp(b, "1"))) goto bad;
		hx711_set_dead(&s->chip[chip], b[0] == '1');
		snprintf(reply, len, "ok t_us=%llu", t);
	} else if (!strcmp(cmd, "rate") && n == 3) {
		int chip;
		double hz = strtod(b, &end);
		if (parse_chip(a, &chip) || *end || !(hz >= 0.1 && hz <= 1000.0)) goto bad;
		hx711_set_rate(&s->chip[chip], hz);
		snprintf(reply, len, "ok t_us=%llu", t);
	} else if (!strcmp(cmd, "fault") && n == 3) {
		int chip;
		hx711_fault_t f;
		if (parse_chip(a, &chip) || parse_fault(b, &f)) goto bad;
		hx711_set_fault(&s->chip[chip], f);
		snprintf(reply, len, "ok t_us=%llu", t);
	} else if (!strcmp(cmd, "vcc") && n == 2) {
		double v = strtod(a, &end);
		if (*end || !(v >= 1.8 && v <= 5.5)) goto bad;
		set_vcc(s, v);
		snprintf(reply, len, "ok t_us=%llu", t);
	} else if (!strcmp(cmd, "stall") && n == 2) {
		double ms = strtod(a, &end);
		if (*end || !(ms > 0 && ms <= 60000)) goto bad;
		s->stall_until = s->avr->cycle + (uint64_t)(ms * (s->avr->frequency / 1000));
		snprintf(reply, len, "ok t_us=%llu", t);
	} else if (!strcmp(cmd, "time") && n == 1) {
		snprintf(reply, len, "ok t_us=%llu cycles=%llu", t, (unsigned long long)s->avr->cycle);
	} else if (!strcmp(cmd, "stats") && n == 1) {
		stats_json(s, reply, len);
	} else if (!strcmp(cmd, "link") && n == 2) {
		if (strcmp(a, "0") && strcmp(a, "1")) goto bad;
		if (uart_pty_set_link(&s->uart, a[0] == '1') < 0)
			snprintf(reply, len, "error link up failed: %s", strerror(errno));
		else if (a[0] == '1')
			snprintf(reply, len, "ok t_us=%llu pty=%s", t, s->uart.slave_path);
		else
			snprintf(reply, len, "ok t_us=%llu", t);
	} else if (!strcmp(cmd, "run") && n == 1) {
		s->held = 0;
		snprintf(reply, len, "ok t_us=%llu", t);
	} else if (!strcmp(cmd, "pause") && n == 1) {
		s->held = 1;
		snprintf(reply, len, "ok t_us=%llu", t);
	} else if (!strcmp(cmd, "quit") && n == 1) {
		s->stop = 1;
		s->stop_reason = "quit";
		snprintf(reply, len, "ok t_us=%llu", t);
	} else {
		goto bad;
	}
	return;
bad:
	snprintf(reply, len, "error bad command '%.200s' (expected: force T_N R_N | dead 0|1 0|1 | "
			"rate 0|1 HZ | fault 0|1 none|dout_low|dout_high|unpowered|unplugged | vcc V (1.8..5.5) | "
			"stall MS | link 0|1 | time | stats | pause | run | quit)", line);
}

static avr_cycle_count_t poll_cb(avr_t *avr, avr_cycle_count_t when, void *param)
{
	sim_t *s = param;
	control_poll(&s->control);
	uart_pty_poll(&s->uart);
	if (s->profile_from_open && s->uart.host_opens != s->profile_opens) {
		s->profile_opens = s->uart.host_opens;      /* a session opened the port: its person starts now */
		s->force.t0_s = (double)s->uart.last_open_cycle / avr->frequency;
	}
	hx711_poll(&s->chip[0]);
	hx711_poll(&s->chip[1]);
	if (g_signal && !s->stop) {
		s->stop = 1;
		s->stop_reason = g_signal == SIGTERM ? "SIGTERM" : "SIGINT";
	}
	if (++s->polls % 64 == 0 && getppid() != s->parent && !s->stop) {
		s->stop = 1;            /* orphaned (the wrapper was killed): do not run on forever */
		s->stop_reason = "parent exited";
	}
	double t_sim = (double)avr->cycle / avr->frequency;
	if (s->duration_s > 0 && t_sim >= s->duration_s && !s->stop) {
		s->stop = 1;
		s->stop_reason = "duration";
	}
	if (s->realtime) {
		double ahead = t_sim - now_wall_s(s);
		if (ahead > 0.002) {
			struct timespec ts = { (time_t)ahead, (long)((ahead - (time_t)ahead) * 1e9) };
			nanosleep(&ts, NULL);
		}
	}
	return when + (avr_cycle_count_t)POLL_US * (avr->frequency / 1000000);
}

/* Held (at reset with --hold, or after `pause`): serve the control socket and the pty, run nothing,
 * until `run`, `quit` or a signal. The wall clock of the pacing skips the held time. */
static void hold(sim_t *s)
{
	double t0 = now_wall_s(s);
	while (s->held && !s->stop && !g_signal && getppid() == s->parent) {
		control_poll(&s->control);
		uart_pty_poll(&s->uart);
		usleep(1000);
	}
	if (g_signal && !s->stop) {
		s->stop = 1;
		s->stop_reason = g_signal == SIGTERM ? "SIGTERM" : "SIGINT";
	}
	if (getppid() != s->parent && !s->stop) {
		s->stop = 1;
		s->stop_reason = "parent exited";
	}
	double held_s = now_wall_s(s) - t0;
	long long ns = s->wall_start.tv_nsec + (long long)(held_s * 1e9);
	s->wall_start.tv_sec += ns / 1000000000LL;
	s->wall_start.tv_nsec = ns % 1000000000LL;
}

/* At main() (the C runtime has zeroed .bss, the core has not started timer0, the firmware has taken
 * no time yet): advance timer0_overflow_count (1024 us each, little-endian u32), so micros() starts
 * about micros_shift_us later. */
static void apply_micros_shift(sim_t *s)
{
	uint8_t *p = &s->avr->data[s->t0_ovf_addr];
	uint32_t v = p[0] | (p[1] << 8) | (p[2] << 16) | ((uint32_t)p[3] << 24);
	v += (uint32_t)(s->micros_shift_us / 1024);
	p[0] = v; p[1] = v >> 8; p[2] = v >> 16; p[3] = v >> 24;
	s->micros_shift_us = 0;
}

static avr_cycle_count_t poll_cb(avr_t *avr, avr_cycle_count_t when, void *param);

/* A watchdog reset of the AVR (not of the HX711s, which keep converting): simavr's avr_reset
 * clears the I/O registers and every cycle timer but keeps SRAM, as the chip does; the harness then
 * sets WDRF and re-arms its own timers and the UART's flags. */
static void watchdog_reset_board(sim_t *s)
{
	avr_t *avr = s->avr;
	avr_reset(avr);
	avr->data[MCUSR] |= 0x08;          /* WDRF */
	avr_cycle_timer_register(avr, (avr_cycle_count_t)POLL_US * (avr->frequency / 1000000), poll_cb, s);
	for (int i = 0; i < 2; i++)
		hx711_after_avr_reset(&s->chip[i]);
	uart_pty_after_reset(&s->uart);
}

/* One step of the core (as simavr's avr_callback_run_raw) with the sleep time accounted, never
 * sleeping the host: pacing is done by poll_cb. */
static int run_step(sim_t *s)
{
	avr_t *avr = s->avr;
	if (avr->pc == 0) {
		/* at the reset vector: power-on, or a reset (the watchdog's: nothing else jumps there) */
		if (avr->cycle > 0)
			s->resets++;
		s->stall_until = 0;
		if (s->clear_mcusr)
			avr->data[MCUSR] = 0;     /* what optiboot does before it starts the sketch */
	}
	/* Watchdog interrupt-and-reset mode (ATmega328P datasheet, WDTCSR): serving the interrupt
	 * clears WDIE, and the next timeout without a WDR resets with WDRF set. simavr 1.6 serves the
	 * interrupt but neither clears WDIE nor keeps the timer running, so the harness does both. */
	if (avr->pc == WDT_VECTOR_ADDR) {
		uint8_t w = avr->data[WDTCSR];
		avr->data[WDTCSR] = (uint8_t)(w & ~(1u << WDIE));
		s->wdt_interrupts++;
		if (w & (1u << WDE)) {
			unsigned wdp = (w & 7u) | ((w >> 2) & 8u);     /* WDP3 is bit 5 */
			s->wdt_reset_at = avr->cycle + ((uint64_t)2048 << wdp) * avr->frequency / 128000;
		}
	}
	if (avr->flash[avr->pc] == 0xA8 && avr->flash[avr->pc + 1] == 0x95) {
		s->last_wdr_cycle = avr->cycle;   /* WDR: the period starts again, no reset is due */
		s->wdt_reset_at = 0;
	}
	if (s->wdt_reset_at && avr->cycle >= s->wdt_reset_at) {
		s->wdt_reset_at = 0;
		watchdog_reset_board(s);
		return avr->state;
	}
	if (s->stall_until && avr->cycle < s->stall_until && avr->state == cpu_Running && avr->sreg[S_I]) {
		/* `stall`: the main loop hangs in a tight loop with interrupts enabled (interrupt handlers
		 * still run, with I cleared, so they are not stalled) */
		avr->cycle += 2;
		s->stalled_cycles += 2;
		avr_cycle_timer_process(avr);
		avr_service_interrupts(avr);
		return avr->state;
	}
	avr_flashaddr_t new_pc = avr->pc;
	if (s->micros_shift_us && avr->pc == s->main_addr)
		apply_micros_shift(s);
	if (avr->state == cpu_Running)
		new_pc = avr_run_one(avr);
	avr_cycle_count_t sleep = avr_cycle_timer_process(avr);
	avr->pc = new_pc;
	if (avr->state == cpu_Sleeping) {
		if (!avr->sreg[S_I]) {
			avr->state = cpu_Done;
			return avr->state;
		}
		avr->cycle += 1 + sleep;
		s->sleep_cycles += 1 + sleep;
		s->sleeps++;
	}
	if (avr->state == cpu_Running || avr->state == cpu_Sleeping)
		avr_service_interrupts(avr);
	return avr->state;
}

/* The EEPROM's bytes, found among the AVR's io modules (simavr 1.6's EEPROM ioctls do not
 * answer here, the module's own buffer is reliable). */
static uint8_t *eeprom_bytes(sim_t *s, uint16_t *size)
{
	for (avr_io_t *io = s->avr->io_port; io; io = io->next)
		if (io->kind && !strcmp(io->kind, "eeprom")) {
			avr_eeprom_t *e = (avr_eeprom_t *)io;
			*size = e->size;
			return e->eeprom;
		}
	return NULL;
}

/* --eeprom: the EEPROM image (1 KiB, raw) survives runs, as the chip's does power cycles. */
static void eeprom_load(sim_t *s)
{
	if (!s->eeprom_path)
		return;
	uint16_t size = 0;
	uint8_t *ee = eeprom_bytes(s, &size);
	if (!ee || size != 1024)
		die("--eeprom: the simulated ATmega328P has no 1 KiB EEPROM%s%s", "", "");
	FILE *f = fopen(s->eeprom_path, "rb");
	if (!f) {
		if (errno == ENOENT)
			return;        /* a new board: erased EEPROM (0xFF) */
		die("--eeprom %s: %s", s->eeprom_path, strerror(errno));
	}
	size_t n = fread(ee, 1, size, f);
	int extra = fgetc(f) != EOF;
	fclose(f);
	if (n != size || extra)
		die("--eeprom %s: expected a %s-byte EEPROM image", s->eeprom_path, "1024");
}

static void eeprom_save(sim_t *s)
{
	if (!s->eeprom_path)
		return;
	uint16_t size = 0;
	uint8_t *ee = eeprom_bytes(s, &size);
	char tmp[4200];
	snprintf(tmp, sizeof(tmp), "%s.tmp", s->eeprom_path);
	FILE *f = ee ? fopen(tmp, "wb") : NULL;
	if (!f || fwrite(ee, 1, size, f) != size || fclose(f) != 0 || rename(tmp, s->eeprom_path) != 0)
		fprintf(stderr, "alfs-simuno: could not write the EEPROM image %s: %s\n", s->eeprom_path,
				strerror(errno));
}

static void parse_pair(const char *opt, const char *arg, double out[2])
{
	char *end;
	out[0] = strtod(arg, &end);
	if (*end != ',')
		die("%s: expected two comma-separated numbers, got '%s'", opt, arg);
	out[1] = strtod(end + 1, &end);
	if (*end)
		die("%s: expected two comma-separated numbers, got '%s'", opt, arg);
}

static void usage(FILE *f)
{
	fprintf(f,
		"usage: alfs-simuno --elf FIRMWARE.elf [options]\n"
		"  --pty-link PATH       also make PATH a symlink to the pty\n"
		"  --control PATH        Unix socket for the control channel\n"
		"                        (force/dead/rate/link/time/stats/pause/run/quit)\n"
		"  --truth-log PATH      CSV of every conversion the HX711 models produced\n"
		"  --stats-out PATH      final stats JSON also written here\n"
		"  --profile CSV         load profile t_s,tangential_n,radial_n (linear interpolation)\n"
		"  --profile-from-open   restart the profile whenever a host opens the port (its t_s = 0 then)\n"
		"  --force T_N,R_N       constant force until set otherwise (default 0,0)\n"
		"  --rates-hz A,B        HX711 conversion rates (default 80.0,93.4)\n"
		"  --gain-counts-per-n G0,G1   load-cell gains at PGA 128 (default 4381,4297)\n"
		"  --offset-counts O0,O1       offsets at PGA 128 (default 31250,-18400)\n"
		"  --crosstalk X01,X10         off-diagonal cross-talk (default 0.015,-0.012)\n"
		"  --noise-nv RMS        input-referred noise, nV rms (default 90)\n"
		"  --rated-force-n R0,R1       load-cell rated capacities, N (default 490.3,490.3)\n"
		"  --nonlinearity-pct-fs N0,N1 terminal-line non-linearity, %% of rated output (default 0.05,0.05)\n"
		"  --hysteresis-pct-fs H0,H1   hysteresis over 0..rated..0, %% of rated output (default 0.05,0.05)\n"
		"  --seed N              noise seed (default 1)\n"
		"  --vcc-v V             supply voltage (AVCC) the firmware measures (default 5.0)\n"
		"  --fault CHIP:KIND     start with a board fault (none|dout_low|dout_high|unpowered|unplugged)\n"
		"  --clear-mcusr         clear MCUSR at every reset, as a stock Uno's optiboot does\n"
		"  --eeprom PATH         EEPROM image (1 KiB): loaded at start if it exists, saved at the end\n"
		"  --realtime            pace to real time (default: as fast as possible)\n"
		"  --duration-s S        stop after S simulated seconds\n"
		"  --micros-start-us US  start the firmware's micros() at about US (1024 us steps, set at main()),\n"
		"                        to reach its 32-bit wrap (71.6 min) quickly (Arduino core firmware only)\n"
		"  --hold                stay at reset until the control command `run` (open the pty first)\n");
}

int main(int argc, char **argv)
{
	static sim_t sim;
	sim_t *s = &sim;
	const char *elf = NULL, *link = NULL, *control_path = NULL, *truth_path = NULL, *profile = NULL;
	double rates[2] = { 80.0, 93.4 }, pair[2];
	unsigned long long seed = 1;
	loadcell_defaults(&s->model);
	static const struct option opts[] = {
		{ "elf", required_argument, 0, 'e' }, { "pty-link", required_argument, 0, 'l' },
		{ "control", required_argument, 0, 'c' }, { "truth-log", required_argument, 0, 't' },
		{ "stats-out", required_argument, 0, 'o' }, { "profile", required_argument, 0, 'p' },
		{ "force", required_argument, 0, 'f' }, { "rates-hz", required_argument, 0, 'r' },
		{ "gain-counts-per-n", required_argument, 0, 'g' },
		{ "offset-counts", required_argument, 0, 'O' }, { "crosstalk", required_argument, 0, 'x' },
		{ "noise-nv", required_argument, 0, 'n' }, { "rated-force-n", required_argument, 0, 'C' },
		{ "nonlinearity-pct-fs", required_argument, 0, 'N' }, { "hysteresis-pct-fs", required_argument, 0, 'Y' }, { "seed", required_argument, 0, 's' },
		{ "realtime", no_argument, 0, 'R' }, { "duration-s", required_argument, 0, 'd' },
		{ "micros-start-us", required_argument, 0, 'M' }, { "hold", no_argument, 0, 'H' },
		{ "vcc-v", required_argument, 0, 'V' }, { "fault", required_argument, 0, 'F' },
		{ "clear-mcusr", no_argument, 0, 'Z' }, { "eeprom", required_argument, 0, 'E' },
		{ "profile-from-open", no_argument, 0, 'P' },
		{ "help", no_argument, 0, 'h' }, { 0, 0, 0, 0 } };
	hx711_fault_t start_fault[2] = { HX711_FAULT_NONE, HX711_FAULT_NONE };
	s->vcc_v = 5.0;
	int c;
	char *end;
	while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
		switch (c) {
		case 'e': elf = optarg; break;
		case 'l': link = optarg; break;
		case 'c': control_path = optarg; break;
		case 't': truth_path = optarg; break;
		case 'o': s->stats_out = optarg; break;
		case 'p': profile = optarg; break;
		case 'f': parse_pair("--force", optarg, s->force.live_force_n); break;
		case 'r': parse_pair("--rates-hz", optarg, rates);
			if (!(rates[0] >= 0.1 && rates[0] <= 1000 && rates[1] >= 0.1 && rates[1] <= 1000))
				die("--rates-hz: expected rates in 0.1..1000 Hz, got '%s'%s", optarg, "");
			break;
		case 'g': parse_pair("--gain-counts-per-n", optarg, s->model.gain_counts_per_n); break;
		case 'O': parse_pair("--offset-counts", optarg, s->model.offset_counts); break;
		case 'x': parse_pair("--crosstalk", optarg, pair);
			s->model.crosstalk[0][1] = pair[0];
			s->model.crosstalk[1][0] = pair[1];
			break;
		case 'n': s->model.noise_nv_rms = strtod(optarg, &end);
			if (*end || s->model.noise_nv_rms < 0)
				die("--noise-nv: expected a non-negative number, got '%s'%s", optarg, "");
			break;
		case 'C': parse_pair("--rated-force-n", optarg, s->model.rated_force_n);
			if (!(s->model.rated_force_n[0] > 0 && s->model.rated_force_n[1] > 0 &&
					isfinite(s->model.rated_force_n[0]) && isfinite(s->model.rated_force_n[1])))
				die("--rated-force-n: expected two positive numbers, got '%s'%s", optarg, "");
			break;
		case 'N': parse_pair("--nonlinearity-pct-fs", optarg, s->model.nonlinearity_pct_fs);
			if (!(fabs(s->model.nonlinearity_pct_fs[0]) <= 10 && fabs(s->model.nonlinearity_pct_fs[1]) <= 10))
				die("--nonlinearity-pct-fs: expected two numbers in -10..10 (%% of rated output), got '%s'%s",
						optarg, "");
			break;
		case 'Y': parse_pair("--hysteresis-pct-fs", optarg, s->model.hysteresis_pct_fs);
			if (!(s->model.hysteresis_pct_fs[0] >= 0 && s->model.hysteresis_pct_fs[0] <= 10 &&
					s->model.hysteresis_pct_fs[1] >= 0 && s->model.hysteresis_pct_fs[1] <= 10))
				die("--hysteresis-pct-fs: expected two numbers in 0..10 (%% of rated output), got '%s'%s",
						optarg, "");
			break;
		case 's': seed = strtoull(optarg, &end, 0);
			if (*end) die("--seed: expected an integer, got '%s'%s", optarg, "");
			break;
		case 'R': s->realtime = 1; break;
		case 'H': s->held = 1; break;
		case 'M': s->micros_shift_us = strtoull(optarg, &end, 0);
			if (*end || s->micros_shift_us >= (1ULL << 32))
				die("--micros-start-us: expected 0..4294967295, got '%s'%s", optarg, "");
			break;
		case 'd': s->duration_s = strtod(optarg, &end);
			if (*end || s->duration_s <= 0)
				die("--duration-s: expected a positive number, got '%s'%s", optarg, "");
			break;
		case 'V': s->vcc_v = strtod(optarg, &end);
			if (*end || !(s->vcc_v >= 1.8 && s->vcc_v <= 5.5))
				die("--vcc-v: expected a voltage in 1.8..5.5, got '%s'%s", optarg, "");
			break;
		case 'F': {
			int chip;
			char tok[2] = { optarg[0], 0 };
			if (parse_chip(tok, &chip) || optarg[1] != ':' || parse_fault(optarg + 2, &start_fault[chip]))
				die("--fault: expected CHIP:KIND (CHIP 0|1, KIND none|dout_low|dout_high|unpowered|"
						"unplugged), got '%s'%s", optarg, "");
			break;
		}
		case 'Z': s->clear_mcusr = 1; break;
		case 'P': s->profile_from_open = 1; break;
		case 'E': s->eeprom_path = optarg; break;
		case 'h': usage(stdout); return 0;
		default: usage(stderr); return 2;
		}
	}
	if (!elf) {
		usage(stderr);
		die("--elf FIRMWARE.elf is required%s%s", "", "");
	}
	if (access(elf, R_OK) != 0)
		die("firmware ELF %s: %s (build it with tools/build_firmware.sh)", elf, strerror(errno));
	if (profile) {
		char err[600];
		if (force_load_profile(&s->force, profile, err, sizeof(err)) < 0)
			die("%s%s", err, "");
	} else if (s->profile_from_open) {
		die("--profile-from-open needs --profile CSV%s%s", "", "");
	}

	elf_firmware_t fw;
	memset(&fw, 0, sizeof(fw));
	if (elf_read_firmware(elf, &fw) != 0)
		die("firmware ELF %s: not a readable AVR ELF%s", elf, "");
	/* Arduino ELFs carry no .mmcu section: the board is an Uno */
	snprintf(fw.mmcu, sizeof(fw.mmcu), "atmega328p");
	fw.frequency = F_CPU_HZ;
	s->avr = avr_make_mcu_by_name(fw.mmcu);
	if (!s->avr)
		die("simavr has no %s core%s", fw.mmcu, "");
	if (s->micros_shift_us) {
		int have_main = 0;
		for (uint32_t i = 0; i < fw.symbolcount; i++) {
			if (!strcmp(fw.symbol[i]->symbol, "timer0_overflow_count"))
				s->t0_ovf_addr = (uint16_t)(fw.symbol[i]->addr & 0xFFFF);
			if (!strcmp(fw.symbol[i]->symbol, "main")) {
				s->main_addr = fw.symbol[i]->addr;
				have_main = 1;
			}
		}
		if (!s->t0_ovf_addr || !have_main)
			die("--micros-start-us: %s lacks the symbols main and timer0_overflow_count (Arduino core)%s",
					elf, "");
	}
	avr_init(s->avr);
	s->avr->log = LOG_ERROR;
	avr_load_firmware(s->avr, &fw);
	s->avr->frequency = F_CPU_HZ;
	set_vcc(s, s->vcc_v);
	s->avr->aref = s->avr->avcc;
	eeprom_load(s);

	if (truth_path) {
		s->truth = fopen(truth_path, "w");
		if (!s->truth)
			die("truth log %s: %s", truth_path, strerror(errno));
		setvbuf(s->truth, NULL, _IOFBF, 1 << 16);
		hx711_truth_header(s->truth);
	}
	if (uart_pty_open(&s->uart, s->avr, link) < 0)
		die("pty%s: %s", link ? " link" : "", strerror(errno));
	s->port_d.avr = s->avr;
	s->port_d.name = 'D';
	s->port_d.value = 0xFF;
	s->port_d.port_addr = PORTD;
	s->port_d.ddr_addr = DDRD;
	hx711_init(&s->chip[0], s->avr, 0, &s->port_d, 2, 'D', 4, rates[0], &s->model, &s->force, seed,
			s->truth);
	hx711_init(&s->chip[1], s->avr, 1, &s->port_d, 3, 'D', 5, rates[1], &s->model, &s->force, seed,
			s->truth);
	for (int i = 0; i < 2; i++)
		hx711_set_fault(&s->chip[i], start_fault[i]);
	s->control.listen_fd = -1;
	if (control_path && control_open(&s->control, control_path, handle_command, s) < 0)
		die("control socket %s: %s", control_path, strerror(errno));

	struct sigaction sa = { .sa_handler = on_signal };
	sigemptyset(&sa.sa_mask);
	sigaction(SIGTERM, &sa, NULL);
	sigaction(SIGINT, &sa, NULL);
	signal(SIGPIPE, SIG_IGN);

	if (s->held && !control_path)
		die("--hold needs --control (the `run` command releases it)%s%s", "", "");
	printf("SIMUNO READY pty=%s control=%s\n", s->uart.slave_path, control_path ? control_path : "");
	fflush(stdout);
	s->parent = getppid();
	clock_gettime(CLOCK_MONOTONIC, &s->wall_start);
	avr_cycle_timer_register(s->avr, (avr_cycle_count_t)POLL_US * (F_CPU_HZ / 1000000), poll_cb, s);

	if (g_signal && !s->stop) {
		s->stop = 1;
		s->stop_reason = g_signal == SIGTERM ? "SIGTERM" : "SIGINT";
	}
	while (!s->stop) {
		if (s->held) {
			hold(s);
			continue;
		}
		int state = run_step(s);
		if (state == cpu_Done || state == cpu_Crashed) {
			s->stop_reason = state == cpu_Done ? "firmware stopped (sleep with interrupts off)"
				: "firmware crashed";
			break;
		}
	}
	for (int i = 0; i < 2; i++)
		hx711_flush_truth(&s->chip[i]);
	if (s->truth)
		fclose(s->truth);
	eeprom_save(s);
	uart_pty_close(&s->uart);
	control_close(&s->control);

	static char json[8192];
	stats_json(s, json, sizeof(json));
	printf("SIMUNO STATS {\"stop_reason\":\"%s\",%s\n", s->stop_reason ? s->stop_reason : "", json + 1);
	fflush(stdout);
	if (s->stats_out) {
		FILE *f = fopen(s->stats_out, "w");
		if (f) {
			fprintf(f, "{\"stop_reason\":\"%s\",%s\n", s->stop_reason ? s->stop_reason : "", json + 1);
			fclose(f);
		}
	}
	return (s->avr->state == cpu_Crashed) ? 1 : 0;
}
