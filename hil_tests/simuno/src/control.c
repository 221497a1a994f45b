/* control.c - non-blocking Unix-socket line server for the control channel (see control.h). */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>
#include "control.h"

int control_open(control_t *c, const char *path, control_handler_t handler, void *ctx)
{
	memset(c, 0, sizeof(*c));
	for (int i = 0; i < CONTROL_MAX_CLIENTS; i++)
		c->clients[i].fd = -1;
	c->handler = handler;
	c->ctx = ctx;
	struct sockaddr_un addr = { .sun_family = AF_UNIX };
	if (strlen(path) >= sizeof(addr.sun_path)) {
		errno = ENAMETOOLONG;
		return -1;
	}
	snprintf(addr.sun_path, sizeof(addr.sun_path), "%s", path);
	snprintf(c->path, sizeof(c->path), "%s", path);
	unlink(path);
	c->listen_fd = socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
	if (c->listen_fd < 0)
		return -1;
	mode_t old = umask(0177);     /* the socket is the owner's only (0600): it drives the board's faults */
	int bound = bind(c->listen_fd, (struct sockaddr *)&addr, sizeof(addr));
	umask(old);
	if (bound < 0 || listen(c->listen_fd, 4) < 0)
		return -1;
	return 0;
}

static void drop(control_client_t *cl)
{
	close(cl->fd);
	cl->fd = -1;
	cl->len = 0;
}

static void send_all(int fd, const char *s, size_t n)
{
	/* replies are short; the socket buffer takes them. A client that stops reading loses replies. */
	while (n > 0) {
		ssize_t w = send(fd, s, n, MSG_NOSIGNAL | MSG_DONTWAIT);
		if (w <= 0)
			return;
		s += w;
		n -= (size_t)w;
	}
}

void control_poll(control_t *c)
{
	if (c->listen_fd < 0)
		return;
	int fd;
	while ((fd = accept4(c->listen_fd, NULL, NULL, SOCK_NONBLOCK | SOCK_CLOEXEC)) >= 0) {
		int placed = 0;
		for (int i = 0; i < CONTROL_MAX_CLIENTS && !placed; i++)
			if (c->clients[i].fd < 0) {
				c->clients[i].fd = fd;
				c->clients[i].len = 0;
				placed = 1;
			}
		if (!placed) {
			send_all(fd, "error too many control clients\n", 31);
			close(fd);
		}
	}
	for (int i = 0; i < CONTROL_MAX_CLIENTS; i++) {
		control_client_t *cl = &c->clients[i];
		if (cl->fd < 0)
			continue;
		ssize_t n = recv(cl->fd, cl->buf + cl->len, sizeof(cl->buf) - 1 - cl->len, 0);
		if (n == 0 || (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK)) {
			drop(cl);
			continue;
		}
		if (n > 0)
			cl->len += (size_t)n;
		char *start = cl->buf, *nl;
		while (cl->fd >= 0 && (nl = memchr(start, '\n', cl->len - (size_t)(start - cl->buf)))) {
			*nl = '\0';
			if (nl > start && nl[-1] == '\r')
				nl[-1] = '\0';
			char reply[4096];
			reply[0] = '\0';
			c->handler(c->ctx, start, reply, sizeof(reply) - 1);
			size_t rl = strlen(reply);
			reply[rl++] = '\n';
			send_all(cl->fd, reply, rl);
			start = nl + 1;
		}
		if (cl->fd < 0)
			continue;
		size_t rest = cl->len - (size_t)(start - cl->buf);
		memmove(cl->buf, start, rest);
		cl->len = rest;
		if (cl->len == sizeof(cl->buf) - 1) {
			send_all(cl->fd, "error line too long\n", 20);
			drop(cl);
		}
	}
}

void control_close(control_t *c)
{
	for (int i = 0; i < CONTROL_MAX_CLIENTS; i++)
		if (c->clients[i].fd >= 0)
			drop(&c->clients[i]);
	if (c->listen_fd >= 0) {
		close(c->listen_fd);
		unlink(c->path);
	}
	c->listen_fd = -1;
}
