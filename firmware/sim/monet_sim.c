/* Firmware in the loop: run the Nano firmware (.elf) in simavr with its UART on a
 * pseudo-terminal, and report what the emulated board does on stdout, in simulated time.
 *
 *   monet_sim FIRMWARE.elf LINK [MAX_SECONDS]
 *
 * LINK is a symbolic link to the current pty slave (it survives unplug/replug, like a
 * /dev/serial/by-id path). The harness does the job of libsimavrparts' uart_pty itself, in
 * this one thread, because it must also see the host open the port: opening a real Nano's
 * port pulses DTR and resets the board, so the harness resets the AVR (with EXTRF) when the
 * host opens the pty. Bytes go into the UART at the 115200 baud byte time; simulated time is
 * held no faster than wall time, so the host's wall-clock rates meet the board's clock.
 *
 * Stdin, one command a line: "unplug", "replug", "rc STEERING_US THROTTLE_US MODE_US" (0 = no
 * pulses on that channel) and "quit". Stdout, one event a line, T = simulated microseconds:
 *   READY <pty> <link>          PLUG T <pty>       UNPLUG T       OPEN T     CLOSE T
 *   RESET T external            TX T <hex frame>   RX T <hex frame>   (frames with their 00)
 *   PWM T <steering_us> <throttle_us> <ocr1a> <ocr1b>   (register values, on every change)
 *   PULSE T <pin B1|B2> <high_us>   (a measured pin pulse whose width differs from the last)
 *   TIMER1 T <tccr1a> <tccr1b> <icr1> <ddrb>             END T
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_cycle_timers.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

#define F_CPU 16000000ULL
#define BYTE_CYCLES (F_CPU * 10 / 115200)   /* 8N1: 10 bits a byte */
#define RC_PERIOD_CYCLES (F_CPU / 50)       /* a receiver frame every 20 ms */
#define PWM_SETTLE_CYCLES 16                /* 1 us: far past a two-store 16-bit write */
/* ATmega328P data-space addresses. */
#define A_MCUSR 0x54
#define A_DDRB 0x24
#define A_TCCR1A 0x80
#define A_TCCR1B 0x81
#define A_ICR1L 0x86
#define A_OCR1AL 0x88
#define A_OCR1BL 0x8A

static avr_t *avr;
static const char *link_path;
static int master = -1;
static int host_open;
static char slave_name[128];
static int xon = 1;

static unsigned char rx_fifo[4096];
static size_t rx_head, rx_tail;
static avr_cycle_count_t next_rx_cycle;

static char tx_line[512], rx_line[512];
static size_t tx_len, rx_len;

static unsigned rc_us[3];
static avr_irq_t *rc_pin[3];

static unsigned long long t_us(void)
{
    return (unsigned long long)(avr->cycle * 1000000ULL / F_CPU);
}

static void hex_add(char *line, size_t *len, const char *tag, unsigned char byte)
{
    if (*len + 3 < 400)
        *len += (size_t)sprintf(line + *len, "%02x", byte);
    if (byte == 0) {
        printf("%s %llu %.*s\n", tag, t_us(), (int)*len, line);
        *len = 0;
    }
}

static void uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    unsigned char byte = (unsigned char)value;
    hex_add(tx_line, &tx_len, "TX", byte);
    /* A UART does not wait for a listener: with nobody on the port, bytes are lost. */
    if (master >= 0 && host_open) {
        ssize_t w = write(master, &byte, 1);
        (void)w;
    }
}

static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    xon = 1;
}

static void uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    xon = 0;
}

static unsigned long long pin_rise[2];
static unsigned pin_last_width[2];

static void pwm_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    int ch = (int)(long)param;
    if (value) {
        pin_rise[ch] = avr->cycle;
    } else if (pin_rise[ch]) {
        unsigned w = (unsigned)(((avr->cycle - pin_rise[ch]) * 1000000ULL + F_CPU / 2) / F_CPU);
        if (w != pin_last_width[ch]) {
            pin_last_width[ch] = w;
            printf("PULSE %llu %s %u\n", t_us(), ch ? "B2" : "B1", w);
        }
    }
}

static avr_cycle_count_t rc_fall(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a; (void)when;
    avr_raise_irq(rc_pin[(int)(long)param], 0);
    return 0;
}

static avr_cycle_count_t rc_frame(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)param;
    for (long ch = 0; ch < 3; ch++) {
        if (!rc_us[ch])
            continue;
        avr_raise_irq(rc_pin[ch], 1);
        avr_cycle_timer_register(a, rc_us[ch] * (F_CPU / 1000000ULL), rc_fall, (void *)ch);
    }
    return when + RC_PERIOD_CYCLES;
}

static void plug(void)
{
    int slave;
    struct termios tio;
    if (openpty(&master, &slave, slave_name, NULL, NULL) < 0) {
        perror("openpty");
        exit(1);
    }
    tcgetattr(slave, &tio);
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    close(slave);  /* nobody holds the slave: POLLHUP until the host opens it */
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    host_open = 0;
    char tmp[4096];
    snprintf(tmp, sizeof tmp, "%s.new", link_path);
    unlink(tmp);
    if (symlink(slave_name, tmp) < 0 || rename(tmp, link_path) < 0) {
        perror("symlink");
        exit(1);
    }
}

static void unplug(void)
{
    unlink(link_path);
    if (master >= 0)
        close(master);
    master = -1;
    host_open = 0;
    rx_head = rx_tail = 0;
}

static void board_reset(void)
{
    avr_reset(avr);
    avr->data[A_MCUSR] = 0x02;  /* EXTRF: the reset pin, which the DTR pulse drives */
    rx_head = rx_tail = 0;      /* the bootloader would eat what was in flight */
    rx_len = 0;
    xon = 1;
    avr_cycle_timer_register(avr, RC_PERIOD_CYCLES, rc_frame, NULL);
    printf("RESET %llu external\n", t_us());
}

static void poll_port(void)
{
    if (master < 0)
        return;
    struct pollfd p = {.fd = master, .events = POLLIN};
    if (poll(&p, 1, 0) < 0)
        return;
    /* What the host wrote before it closed the port is still received, as a UART receives
     * every byte sent: read first, and count the port as closed only once it is drained (the
     * DISARM a stopping bridge writes as it exits; monet_ros/vehicle/virtual_arduino.py reads
     * in the same order, for the same reason). */
    unsigned char buf[256];
    ssize_t n = 0;
    if (p.revents & POLLIN) {
        n = read(master, buf, sizeof buf);  /* -1 (EIO) once the closed port is drained */
        if (n < 0)
            n = 0;
    }
    if ((p.revents & POLLHUP) && n == 0) {
        if (host_open) {
            host_open = 0;
            printf("CLOSE %llu\n", t_us());
        }
        return;
    }
    if (!host_open) {
        host_open = 1;
        printf("OPEN %llu\n", t_us());
        board_reset();
    }
    for (ssize_t i = 0; i < n; i++) {
        if (rx_head - rx_tail < sizeof rx_fifo)
            rx_fifo[rx_head++ % sizeof rx_fifo] = buf[i];
    }
}

static void feed_uart(avr_irq_t *in)
{
    if (rx_head == rx_tail || !xon || avr->cycle < next_rx_cycle)
        return;
    unsigned char byte = rx_fifo[rx_tail++ % sizeof rx_fifo];
    hex_add(rx_line, &rx_len, "RX", byte);
    avr_raise_irq(in, byte);
    next_rx_cycle = avr->cycle + BYTE_CYCLES;
}

static int command_line(const char *line)
{
    if (!strncmp(line, "unplug", 6)) {
        unplug();
        printf("UNPLUG %llu\n", t_us());
    } else if (!strncmp(line, "replug", 6)) {
        plug();
        printf("PLUG %llu %s\n", t_us(), slave_name);
    } else if (!strncmp(line, "rc", 2)) {
        sscanf(line + 2, "%u %u %u", &rc_us[0], &rc_us[1], &rc_us[2]);
    } else if (!strncmp(line, "quit", 4)) {
        return 0;
    }
    return 1;
}

/* Read what stdin holds and run every complete line. Plain read(), not stdio: a FILE buffer
 * could hold a second line ("unplug\nreplug\n" written together) that poll() no longer
 * reports, and that command would never run. Returns 0 on "quit" or end of input. */
static int commands(void)
{
    static char buf[1024];
    static size_t len;
    ssize_t n = read(0, buf + len, sizeof buf - 1 - len);
    if (n == 0)
        return 0;
    if (n < 0)
        return 1;  /* EAGAIN: nothing after all */
    len += (size_t)n;
    buf[len] = '\0';
    char *start = buf, *end;
    while ((end = strchr(start, '\n')) != NULL) {
        *end = '\0';
        if (!command_line(start))
            return 0;
        start = end + 1;
    }
    len = strlen(start);
    memmove(buf, start, len + 1);
    if (len == sizeof buf - 1)
        len = 0;  /* a line longer than the buffer: drop it */
    return 1;
}

static double wall_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv)
{
    if (argc < 3) {
        fprintf(stderr, "usage: %s FIRMWARE.elf LINK [MAX_SECONDS]\n", argv[0]);
        return 2;
    }
    double max_s = argc > 3 ? atof(argv[3]) : 0.0;
    link_path = argv[2];
    setvbuf(stdout, NULL, _IOLBF, 0);
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "%s: cannot read the firmware\n", argv[1]);
        return 1;
    }
    strcpy(fw.mmcu, "atmega328p");
    fw.frequency = (uint32_t)F_CPU;
    avr = avr_make_mcu_by_name(fw.mmcu);
    if (!avr) {
        fprintf(stderr, "simavr has no atmega328p\n");
        return 1;
    }
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->frequency = (uint32_t)F_CPU;
    avr->log = 0;

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            uart_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            uart_xoff, NULL);
    avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1), pwm_pin,
                            (void *)0L);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 2), pwm_pin,
                            (void *)1L);
    for (int ch = 0; ch < 3; ch++)
        rc_pin[ch] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2 + ch);
    avr_cycle_timer_register(avr, RC_PERIOD_CYCLES, rc_frame, NULL);

    plug();
    printf("READY %s %s\n", slave_name, link_path);
    fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);

    double wall0 = wall_s();
    avr_cycle_count_t next_check = 0;
    unsigned last_a = 0xFFFFFFFF, last_b = 0xFFFFFFFF, last_cfg = 0xFFFFFFFF;
    unsigned cand_a = 0xFFFFFFFF, cand_b = 0xFFFFFFFF;
    avr_cycle_count_t cand_cycle = 0;
    for (;;) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            printf("CRASH %llu state %d\n", t_us(), state);
            break;
        }
        /* A 16-bit OCR1x write is two byte stores here, so a value is reported only once it
         * has held for PWM_SETTLE_CYCLES (the half-written one in between never reaches a
         * pulse), with the time it first appeared. */
        unsigned a = avr->data[A_OCR1AL] | (unsigned)avr->data[A_OCR1AL + 1] << 8;
        unsigned b = avr->data[A_OCR1BL] | (unsigned)avr->data[A_OCR1BL + 1] << 8;
        if (a != cand_a || b != cand_b) {
            cand_a = a;
            cand_b = b;
            cand_cycle = avr->cycle;
        } else if ((a != last_a || b != last_b) && avr->cycle - cand_cycle >= PWM_SETTLE_CYCLES) {
            last_a = a;
            last_b = b;
            printf("PWM %llu %u %u %u %u\n",
                   (unsigned long long)(cand_cycle * 1000000ULL / F_CPU),
                   (a + 1) / 2, (b + 1) / 2, a, b);
        }
        feed_uart(uart_in);
        if (avr->cycle < next_check)
            continue;
        next_check = avr->cycle + F_CPU / 4000;  /* every 250 us of simulated time */
        unsigned cfg = avr->data[A_TCCR1A] | (unsigned)avr->data[A_TCCR1B] << 8
                       | (unsigned)avr->data[A_DDRB] << 16;
        if (cfg != last_cfg) {
            last_cfg = cfg;
            printf("TIMER1 %llu %u %u %u %u\n", t_us(), avr->data[A_TCCR1A],
                   avr->data[A_TCCR1B],
                   avr->data[A_ICR1L] | (unsigned)avr->data[A_ICR1L + 1] << 8,
                   avr->data[A_DDRB]);
        }
        poll_port();
        struct pollfd in = {.fd = 0, .events = POLLIN};
        if (poll(&in, 1, 0) > 0) {
            if (!commands())
                break;
        }
        double sim = (double)avr->cycle / (double)F_CPU;
        if (max_s > 0 && sim >= max_s)
            break;
        double ahead = sim - (wall_s() - wall0);
        if (ahead > 0.0005) {
            struct timespec ts = {0, (long)(ahead * 1e9)};
            nanosleep(&ts, NULL);
        }
    }
    printf("END %llu\n", t_us());
    unplug();
    return 0;
}
