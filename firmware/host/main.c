/* Host build of the firmware: the portable core and the simulated board's HAL (sim/bridge.c)
 * as a Linux process. The protocol UART is the pseudo-terminal master the launcher hands over
 * (--uart-fd); the HAL's timer, encoders, switches and motor are records on a socket to the
 * physics bridge (--hal-fd), which steps the MuJoCo rig. The host closing the port reads as
 * EIO on the master (no slave open): that is the board's DTR dropping. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "../sim/bridge.h"

static int uart_fd = -1, hal_fd = -1;
static int host_attached = 1;

/* Transmit queue of whole frames (section 8.5: a full buffer drops a report, never an
 * answer): 8 KiB, the kernel's pty buffer behind it. */
#define TXQ_LEN 8192u
static uint8_t txq[TXQ_LEN];
static size_t txq_len;
static unsigned long tx_dropped;

static void tx_flush(void) {
    while (txq_len && host_attached) {
        ssize_t n = write(uart_fd, txq, txq_len);
        if (n < 0) {
            if (errno == EINTR)
                continue;
            if (errno == EIO) { /* nobody holds the slave: the bytes go nowhere */
                txq_len = 0;
            }
            return;
        }
        memmove(txq, txq + n, txq_len - (size_t)n);
        txq_len -= (size_t)n;
    }
}

void sim_uart_send(const uint8_t *data, size_t n, int droppable) {
    if (!host_attached)
        return;
    if (txq_len + n > TXQ_LEN) {
        if (droppable) {
            tx_dropped++;
            return;
        }
        /* an answer and 8 KiB unread: a host that does not read. Keep the frame being written
         * (its delimiter ends it) and give the queued ones up, so no frame goes out cut. */
        uint8_t *end = memchr(txq, 0, txq_len);
        txq_len = end ? (size_t)(end - txq) + 1 : 0;
        tx_dropped++;
        if (txq_len + n > TXQ_LEN)
            return;
    }
    memcpy(txq + txq_len, data, n);
    txq_len += n;
    tx_flush();
}

void sim_bridge_send(const uint8_t *data, size_t n) {
    while (n) {
        ssize_t k = write(hal_fd, data, n);
        if (k < 0) {
            if (errno == EINTR || errno == EAGAIN)
                continue;
            exit(0); /* the bridge is gone: so is the rig */
        }
        data += k;
        n -= (size_t)k;
    }
}

static int read_uart(void) {
    uint8_t buf[512];
    ssize_t n = read(uart_fd, buf, sizeof buf);
    if (n > 0) {
        if (!host_attached)
            host_attached = 1;
        sim_uart_rx(buf, (size_t)n);
        return 1;
    }
    if (n < 0 && errno == EIO) {
        if (host_attached) {
            host_attached = 0;
            txq_len = 0;
            sim_port_closed();
        }
        return 0;
    }
    if (n < 0 && errno == EAGAIN && !host_attached)
        host_attached = 1; /* a slave is open again, nothing sent yet */
    return 0;
}

static int arg_fd(int argc, char **argv, const char *name) {
    for (int i = 1; i + 1 < argc; i++)
        if (strcmp(argv[i], name) == 0)
            return atoi(argv[i + 1]);
    fprintf(stderr, "firmware-host: %s FD is required\n", name);
    exit(2);
}

int main(int argc, char **argv) {
    uart_fd = arg_fd(argc, argv, "--uart-fd");
    hal_fd = arg_fd(argc, argv, "--hal-fd");
    /* never block: a full pty drops a report (section 8.5), a quiet one must not stop the tick */
    if (fcntl(uart_fd, F_SETFL, fcntl(uart_fd, F_GETFL) | O_NONBLOCK) < 0)
        return 2;
    for (;;) {
        struct pollfd p[2] = {{hal_fd, POLLIN, 0}, {uart_fd, POLLIN, 0}};
        if (txq_len)
            p[1].events |= POLLOUT;
        /* no host: the master always reads EIO, so look for a new one every 50 ms */
        int n = poll(p, host_attached ? 2 : 1, host_attached ? -1 : 50);
        if (n < 0 && errno != EINTR)
            return 1;
        if (p[0].revents & (POLLIN | POLLHUP)) {
            uint8_t buf[1024];
            ssize_t k = read(hal_fd, buf, sizeof buf);
            if (k <= 0)
                return 0; /* the bridge closed: exit */
            sim_bridge_feed(buf, (size_t)k);
        }
        if (!host_attached || (p[1].revents & (POLLIN | POLLHUP | POLLERR)))
            read_uart();
        if (p[1].revents & POLLOUT)
            tx_flush();
    }
}
