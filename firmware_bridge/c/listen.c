/* edge-ttc-listen: read a tty (or stdin) and print the edge-ttc frames decoded from it.
 *
 *   edge-ttc-listen [--json] [--baud N] [--count N] [-v] PORT|-
 *
 * One line per frame (text, or JSON objects with the same keys as `edge-ttc listen --json`),
 * then, on EOF, device loss (EIO), SIGINT/SIGTERM or --count, one COUNTERS line.
 * It exists to show the C decoder working on a real line; it is host code, so stdio is fine.
 */
#define _DEFAULT_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

#include "edge_ttc_link.h"

static volatile sig_atomic_t g_stop = 0;

static void on_signal(int sig) {
    (void)sig;
    g_stop = 1;
}

static int baud_constant(long baud, speed_t *out) {
    static const struct { long baud; speed_t code; } table[] = {
        {9600, B9600}, {19200, B19200}, {38400, B38400}, {57600, B57600}, {115200, B115200},
#ifdef B230400
        {230400, B230400},
#endif
#ifdef B460800
        {460800, B460800},
#endif
#ifdef B921600
        {921600, B921600},
#endif
#ifdef B1000000
        {1000000, B1000000},
#endif
#ifdef B2000000
        {2000000, B2000000},
#endif
    };
    size_t i;
    for (i = 0; i < sizeof table / sizeof table[0]; i++) {
        if (table[i].baud == baud) {
            *out = table[i].code;
            return 0;
        }
    }
    return -1;
}

static int configure_tty(int fd, long baud) {
    struct termios tio;
    speed_t speed;
    if (!isatty(fd)) {
        return 0; /* a pipe or a file: nothing to configure */
    }
    if (tcgetattr(fd, &tio) != 0) {
        return 0; /* a pty master may refuse; raw bytes flow anyway */
    }
    cfmakeraw(&tio);
    tio.c_cflag |= CLOCAL | CREAD;
    tio.c_cc[VMIN] = 1;
    tio.c_cc[VTIME] = 0;
    if (baud_constant(baud, &speed) != 0) {
        fprintf(stderr, "edge-ttc-listen: unsupported baud %ld\n", baud);
        return -1;
    }
    cfsetispeed(&tio, speed);
    cfsetospeed(&tio, speed);
    if (tcsetattr(fd, TCSANOW, &tio) != 0) {
        perror("edge-ttc-listen: tcsetattr");
        return -1;
    }
    return 0;
}

#define PRINT_JSON_(ctype, name) printf(",\"%s\":%lld", #name, (long long)b->name);
#define PRINT_TEXT_(ctype, name) printf(" %s=%lld", #name, (long long)b->name);
#define PRINT_CASE_(UP, low)                                                                   \
    case ETL_TYPE_##UP: {                                                                      \
        const etl_##low *b = &m->u.low;                                                        \
        if (json) {                                                                            \
            ETL_##UP##_FIELDS(PRINT_JSON_)                                                     \
        } else {                                                                               \
            ETL_##UP##_FIELDS(PRINT_TEXT_)                                                     \
        }                                                                                      \
        break;                                                                                 \
    }

static void print_msg(const etl_msg *m, int json) {
    if (json) {
        printf("{\"type\":\"%s\",\"seq\":%u,\"t_us\":%lu", etl_type_name(m->h.type),
               (unsigned)m->h.seq, (unsigned long)m->h.t_us);
    } else {
        printf("%s seq=%u t_us=%lu", etl_type_name(m->h.type), (unsigned)m->h.seq,
               (unsigned long)m->h.t_us);
    }
    switch (m->h.type) {
        ETL_MESSAGES(PRINT_CASE_)
    default:
        break;
    }
    printf(json ? "}\n" : "\n");
}

#define COUNTER_JSON_(name) printf(",\"%s\":%lu", #name, (unsigned long)c->name);
#define COUNTER_TEXT_(name) printf(" %s=%lu", #name, (unsigned long)c->name);

static void print_counters(const etl_counters *c, unsigned long long bytes, int json) {
    if (json) {
        printf("{\"type\":\"COUNTERS\",\"bytes\":%llu", bytes);
        ETL_COUNTERS(COUNTER_JSON_)
        printf("}\n");
    } else {
        printf("COUNTERS bytes=%llu", bytes);
        ETL_COUNTERS(COUNTER_TEXT_)
        printf("\n");
    }
}

static void usage(void) {
    fprintf(stderr, "usage: edge-ttc-listen [--json] [--baud N] [--count N] [-v] PORT|-\n");
}

int main(int argc, char **argv) {
    const char *port = NULL;
    int json = 0, verbose = 0, fd, i;
    long baud = 921600;
    unsigned long count = 0, frames = 0;
    unsigned long long bytes = 0;
    static uint8_t payload[ETL_MAX_PAYLOAD];
    uint8_t chunk[256];
    etl_decoder dec;
    etl_msg msg;
    struct sigaction sa;

    for (i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--json") == 0) {
            json = 1;
        } else if (strcmp(argv[i], "-v") == 0) {
            verbose = 1;
        } else if (strcmp(argv[i], "--baud") == 0 && i + 1 < argc) {
            baud = strtol(argv[++i], NULL, 10);
        } else if (strcmp(argv[i], "--count") == 0 && i + 1 < argc) {
            count = strtoul(argv[++i], NULL, 10);
        } else if (port == NULL && argv[i][0] != '\0' && (argv[i][0] != '-' || argv[i][1] == '\0')) {
            port = argv[i];
        } else {
            usage();
            return 2;
        }
    }
    if (port == NULL) {
        usage();
        return 2;
    }
    if (strcmp(port, "-") == 0) {
        fd = STDIN_FILENO;
    } else {
        fd = open(port, O_RDONLY | O_NOCTTY);
        if (fd < 0) {
            fprintf(stderr, "edge-ttc-listen: cannot open %s: %s\n", port, strerror(errno));
            return 2;
        }
    }
    if (configure_tty(fd, baud) != 0) {
        return 2;
    }
    if (etl_decoder_init(&dec, payload, sizeof payload) != 0) {
        fprintf(stderr, "edge-ttc-listen: decoder buffer too small\n");
        return 2;
    }
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal; /* no SA_RESTART: read() returns EINTR and we stop */
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    setvbuf(stdout, NULL, _IOLBF, 0);

    while (!g_stop && (count == 0 || frames < count)) {
        ssize_t n = read(fd, chunk, sizeof chunk), k;
        if (n == 0) {
            break; /* EOF: the writer closed a pipe or file */
        }
        if (n < 0) {
            if (errno == EINTR || errno == EAGAIN) {
                continue;
            }
            if (verbose || errno != EIO) {
                fprintf(stderr, "edge-ttc-listen: read: %s\n", strerror(errno));
            }
            break; /* EIO: the other end of the line is gone */
        }
        bytes += (unsigned long long)n;
        for (k = 0; k < n; k++) {
            etl_result r = etl_feed(&dec, chunk[k], &msg);
            if (r == ETL_FRAME) {
                print_msg(&msg, json);
                frames++;
            } else if (r != ETL_NONE && verbose) {
                fprintf(stderr, "edge-ttc-listen: %s\n", etl_result_name(r));
            }
        }
    }
    print_counters(&dec.counters, bytes, json);
    return 0;
}
