/* TCP link for the host build: one client at a time on 127.0.0.1, on fds 0/1; a client that
 * disconnects is replaced by the next one (the device keeps serving). */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE
#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "sp_protocol_link.h"

static int listen_fd = -1;

int sp_link_tcp_listen(int port)
{
    signal(SIGPIPE, SIG_IGN); /* a vanished client must not kill the device */
    listen_fd = socket(AF_INET, SOCK_STREAM, 0);
    if (listen_fd < 0) {
        return -1;
    }
    int one = 1;
    setsockopt(listen_fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (bind(listen_fd, (struct sockaddr *)&a, sizeof a) != 0 || listen(listen_fd, 1) != 0) {
        close(listen_fd);
        listen_fd = -1;
        return -1;
    }
    socklen_t len = sizeof a;
    if (getsockname(listen_fd, (struct sockaddr *)&a, &len) != 0) {
        return -1;
    }
    return (int)ntohs(a.sin_port);
}

int sp_link_tcp_accept(long watch_parent)
{
    int c = -1;
    while (c < 0) {
        struct pollfd p = {listen_fd, POLLIN, 0};
        int r = poll(&p, 1, watch_parent != 0 ? 200 : -1);
        if (watch_parent != 0 && (long)getppid() != watch_parent) {
            return 1;
        }
        if (r < 0 && errno != EINTR) {
            return -1;
        }
        if (r <= 0) {
            continue;
        }
        c = accept(listen_fd, NULL, NULL);
        if (c < 0 && errno != EINTR && errno != ECONNABORTED && errno != EAGAIN) {
            return -1;
        }
    }
    /* Nagle off: every reply is one write that must leave at once, not wait for the host's ACK. */
    int one = 1;
    if (setsockopt(c, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one) != 0) {
        close(c);
        return -1;
    }
    if (dup2(c, 0) < 0 || dup2(c, 1) < 0) {
        close(c);
        return -1;
    }
    if (c > 1) {
        close(c);
    }
    return 0;
}

int sp_link_tcp_closed(void)
{
    struct pollfd p = {0, POLLIN, 0};
    if (poll(&p, 1, 0) <= 0) {
        return 0;
    }
    if (p.revents & (POLLHUP | POLLERR | POLLNVAL)) {
        return 1;
    }
    char b;
    ssize_t n = recv(0, &b, 1, MSG_PEEK | MSG_DONTWAIT);
    return n == 0;
}
