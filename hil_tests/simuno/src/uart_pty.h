/* uart_pty.h - the Uno's UART0 on a pseudo-terminal, as the HC-05 link appears to the host.
 *
 * TX bytes (UART_IRQ_OUTPUT) are queued and written to the pty master; bytes the host writes are fed
 * to UART_IRQ_INPUT while the UART's XON/XOFF irqs say its receive FIFO has room. simavr 1.6 times a
 * byte as start + data + parity + stop bits even with parity off (11 bits at 8N1); uart_pty re-derives
 * the byte time from UBRR, U2X and UCSRC whenever the firmware writes them (8N1 at UBRR 34, U2X:
 * 10 bits * 280 cycles = 2800 cycles = 175 us per byte, as on the real Uno), so the TX rate and the
 * firmware's transmit-buffer behaviour match the hardware. While no host has the pty open, TX bytes are
 * dropped (counted in no_host_bytes), as a real link drops them; a host that closes the port leaves
 * nothing behind for the next one. Called by main.c. */
#ifndef SIMUNO_UART_PTY_H
#define SIMUNO_UART_PTY_H
#include <stddef.h>
#include <stdint.h>
#include <simavr/sim_avr.h>

typedef struct byte_ring {
	uint8_t *buf;
	size_t cap, head, tail;   /* head: next write, tail: next read; empty when equal */
} byte_ring_t;

typedef struct uart_pty {
	avr_t *avr;
	struct avr_uart_t *uart;
	int master, slave;        /* slave: -1 once configured (the harness does not hold it: see host_open) */
	char slave_path[256];
	char link_path[512];
	byte_ring_t tx, rx;
	int rx_room;              /* XON seen and no XOFF since */
	uint64_t tx_bytes, rx_bytes, tx_dropped, rx_dropped;
	int down;                 /* link down (control `link 0`): no pty, TX bytes are lost */
	uint64_t link_drops, lost_bytes;
	uint64_t cycles_per_byte; /* as corrected */
	int host_open;            /* a host has the pty open (reading the master does not fail with EIO) */
	uint64_t host_opens, no_host_bytes; /* opens seen; TX bytes lost while no host had the port open */
	uint64_t last_open_cycle; /* simulated cycle at which the last open was seen (the poll that saw it) */
} uart_pty_t;

/* Open the pty (raw, non-blocking), optionally symlink link_path to it, and hook UART0. 0 or -1 (errno). */
int uart_pty_open(uart_pty_t *u, avr_t *avr, const char *link_path);
/* Move bytes both ways without blocking. Called every poll tick by main.c. */
void uart_pty_poll(uart_pty_t *u);
/* Link down: close the pty (the host's reads fail, the symlink goes) and lose TX bytes until up;
 * up: a new pty (new /dev/pts path) and symlink. 0 or -1 (errno). */
int uart_pty_set_link(uart_pty_t *u, int up);
/* Write what is still queued (bounded wait), remove the link, close. */
void uart_pty_close(uart_pty_t *u);

/* After an AVR reset: the UART's flags again (no stdio, no poll sleep). */
void uart_pty_after_reset(uart_pty_t *u);

#endif
