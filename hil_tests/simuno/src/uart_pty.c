/* uart_pty.c - UART0 <-> pty bridge with a hardware-true byte time (see uart_pty.h). */
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>
#include <simavr/sim_avr.h>
#include <simavr/avr_uart.h>
#include "uart_pty.h"
#include "m328p_regs.h"

#define TX_RING_BYTES (4u << 20)
#define RX_RING_BYTES (64u << 10)

static int ring_init(byte_ring_t *r, size_t cap)
{
	r->buf = malloc(cap);
	r->cap = cap;
	r->head = r->tail = 0;
	return r->buf ? 0 : -1;
}

static size_t ring_used(const byte_ring_t *r)
{
	return (r->head + r->cap - r->tail) % r->cap;
}

static int ring_put(byte_ring_t *r, uint8_t b)
{
	if (ring_used(r) == r->cap - 1)
		return -1;
	r->buf[r->head] = b;
	r->head = (r->head + 1) % r->cap;
	return 0;
}

/* Contiguous readable span at the tail. */
static size_t ring_span(const byte_ring_t *r)
{
	return r->head >= r->tail ? r->head - r->tail : r->cap - r->tail;
}

static void tx_cb(struct avr_irq_t *irq, uint32_t value, void *param)
{
	uart_pty_t *u = param;
	(void)irq;
	if (u->down)
		u->lost_bytes++;         /* sent while the link is down: gone, as over a dropped link */
	else if (ring_put(&u->tx, (uint8_t)value) < 0)
		u->tx_dropped++;
	else
		u->tx_bytes++;
}

static void xon_cb(struct avr_irq_t *irq, uint32_t value, void *param)
{
	uart_pty_t *u = param;
	(void)irq;
	if (value)
		u->rx_room = 1;
}

static void xoff_cb(struct avr_irq_t *irq, uint32_t value, void *param)
{
	uart_pty_t *u = param;
	(void)irq;
	if (value)
		u->rx_room = 0;
}

/* Byte time from the registers: (1 start + data + parity + stop bits) * cycles per bit. */
static void fix_byte_time(uart_pty_t *u)
{
	avr_t *avr = u->avr;
	struct avr_uart_t *p = u->uart;
	uint32_t ubrr = avr->data[UBRR0L] | ((avr->data[UBRR0H] & 0x0F) << 8);
	uint8_t ucsra = avr->data[UCSR0A], ucsrb = avr->data[UCSR0B], ucsrc = avr->data[UCSR0C];
	uint64_t cycles_per_bit = (uint64_t)(ubrr + 1) * ((ucsra & (1 << U2X0)) ? 8 : 16);
	static const int databits[] = { 5, 6, 7, 8, 8, 8, 8, 9 };
	int db = databits[((ucsrc >> UCSZ00) & 3) | (((ucsrb >> UCSZ02) & 1) << 2)];
	int parity = ((ucsrc >> UPM00) & 3) ? 1 : 0;
	int stop = (ucsrc & (1 << USBS0)) ? 2 : 1;
	p->cycles_per_byte = cycles_per_bit * (uint64_t)(1 + db + parity + stop);
	u->cycles_per_byte = p->cycles_per_byte;
}

static uart_pty_t *g_uart;  /* io write callbacks get the uart's param; one UART0 per process */

static void ubrr_write_cb(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
	(void)avr; (void)addr; (void)v; (void)param;
	fix_byte_time(g_uart);      /* runs after simavr's own UBRR handler (io write mux) */
}

static void ucsrc_write_cb(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
	(void)param;
	avr->data[addr] = v;        /* no other handler owns UCSR0C: store the value ourselves */
	fix_byte_time(g_uart);
}

/* A new pty (raw, non-blocking master) and, if asked, the symlink to it. */
static int open_pty(uart_pty_t *u)
{
	struct termios tio;
	if (openpty(&u->master, &u->slave, u->slave_path, NULL, NULL) < 0)
		return -1;
	tcgetattr(u->slave, &tio);
	cfmakeraw(&tio);
	cfsetispeed(&tio, B57600);
	cfsetospeed(&tio, B57600);
	tcsetattr(u->slave, TCSANOW, &tio);
	fcntl(u->master, F_SETFL, fcntl(u->master, F_GETFL) | O_NONBLOCK);
	fcntl(u->master, F_SETFD, FD_CLOEXEC);
	/* The slave is not kept: with no host holding it, reading the master fails with EIO, which is how
	 * the bridge knows that nobody listens (the line settings stay with the pty while the master lives). */
	close(u->slave);
	u->slave = -1;
	u->host_open = 0;
	if (u->link_path[0]) {
		unlink(u->link_path);
		if (symlink(u->slave_path, u->link_path) < 0)
			return -1;
	}
	return 0;
}

static void close_pty(uart_pty_t *u)
{
	if (u->link_path[0])
		unlink(u->link_path);
	if (u->master >= 0)
		close(u->master);
	if (u->slave >= 0)
		close(u->slave);
	u->master = u->slave = -1;
	u->host_open = 0;
}

int uart_pty_set_link(uart_pty_t *u, int up)
{
	if (up == !u->down)
		return 0;
	if (!up) {
		u->link_drops++;
		u->lost_bytes += ring_used(&u->tx);     /* in flight: lost with the link */
		u->tx.head = u->tx.tail = 0;
		u->rx.head = u->rx.tail = 0;
		close_pty(u);
		u->slave_path[0] = '\0';
		u->down = 1;
		return 0;
	}
	if (open_pty(u) < 0)
		return -1;
	u->down = 0;
	return 0;
}

int uart_pty_open(uart_pty_t *u, avr_t *avr, const char *link_path)
{
	memset(u, 0, sizeof(*u));
	u->avr = avr;
	u->master = u->slave = -1;
	if (ring_init(&u->tx, TX_RING_BYTES) || ring_init(&u->rx, RX_RING_BYTES)) {
		errno = ENOMEM;
		return -1;
	}
	if (link_path && *link_path)
		snprintf(u->link_path, sizeof(u->link_path), "%s", link_path);
	if (open_pty(u) < 0)
		return -1;
	/* find UART0 among the AVR's io modules */
	for (avr_io_t *io = avr->io_port; io; io = io->next)
		if (io->kind && !strcmp(io->kind, "uart") && ((struct avr_uart_t *)io)->name == '0')
			u->uart = (struct avr_uart_t *)io;
	if (!u->uart) {
		errno = ENODEV;
		return -1;
	}
	uint32_t flags = 0;
	avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
	flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
	avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), tx_cb, u);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), xon_cb, u);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), xoff_cb, u);
	g_uart = u;
	avr_register_io_write(avr, UBRR0L, ubrr_write_cb, u);
	avr_register_io_write(avr, UCSR0C, ucsrc_write_cb, u);
	return 0;
}

void uart_pty_after_reset(uart_pty_t *u)
{
	uint32_t flags = 0;
	avr_ioctl(u->avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
	flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
	avr_ioctl(u->avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
}

void uart_pty_poll(uart_pty_t *u)
{
	if (u->down)
		return;
	/* host -> AVR; and whether a host has the port open at all: a read of the master fails with EIO
	 * exactly when no process holds the slave */
	uint8_t buf[512];
	size_t free_rx = u->rx.cap - 1 - ring_used(&u->rx);
	if (free_rx > sizeof(buf))
		free_rx = sizeof(buf);
	ssize_t n = -1;
	int present;
	if (free_rx > 0) {
		n = read(u->master, buf, free_rx);
		present = !(n < 0 && errno == EIO);
	} else {                  /* the AVR's receive ring is full: leave the host's bytes in the pty */
		struct pollfd pfd = { .fd = u->master, .events = POLLIN };
		present = !(poll(&pfd, 1, 0) == 1 && (pfd.revents & POLLHUP));
	}
	if (present && !u->host_open) {
		u->host_opens++;
		u->last_open_cycle = u->avr->cycle;
	}
	if (!present && u->host_open) {
		/* the host closed the port: what it had not read is gone with it (a real tty flushes on the
		 * last close); without this the next host would read bytes sent before it opened */
		tcflush(u->master, TCIOFLUSH);
	}
	u->host_open = present;
	for (ssize_t i = 0; i < n; i++)
		if (ring_put(&u->rx, buf[i]) < 0)
			u->rx_dropped++;
	avr_irq_t *in = avr_io_getirq(u->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
	while (u->rx_room && ring_used(&u->rx)) {
		uint8_t b = u->rx.buf[u->rx.tail];
		u->rx.tail = (u->rx.tail + 1) % u->rx.cap;
		u->rx_bytes++;
		avr_raise_irq(in, b);    /* may call xoff_cb, which clears rx_room */
	}
	/* AVR -> host. Nobody has the port open: the bytes are lost, as over a real link (an HC-05 with no
	 * RFCOMM connection or a USB-serial bridge whose port is closed drops what the Uno sends), never
	 * queued for the next host to find seconds of stale frames. */
	if (!u->host_open) {
		u->no_host_bytes += ring_used(&u->tx);
		u->tx.head = u->tx.tail = 0;
		return;
	}
	while (ring_used(&u->tx)) {
		size_t span = ring_span(&u->tx);
		ssize_t n = write(u->master, u->tx.buf + u->tx.tail, span);
		if (n <= 0)
			break;           /* EAGAIN: the host is not reading; keep the bytes */
		u->tx.tail = (u->tx.tail + (size_t)n) % u->tx.cap;
	}
}

void uart_pty_close(uart_pty_t *u)
{
	for (int i = 0; i < 50 && !u->down && u->master >= 0 && u->host_open && ring_used(&u->tx); i++) {
		uart_pty_poll(u);
		struct pollfd pfd = { .fd = u->master, .events = POLLOUT };
		poll(&pfd, 1, 10);
	}
	close_pty(u);
	free(u->tx.buf);
	free(u->rx.buf);
}
