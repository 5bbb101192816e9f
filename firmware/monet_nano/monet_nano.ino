// MoNet car firmware for the Arduino Nano (ATmega328P, 16 MHz): serial frames from the Jetson
// (docs/protocol.md) in, steering and throttle PWM out, with the RC receiver's override.
//
// The protocol and the state machine are plain C (monet_proto.c, monet_core.c, no Arduino
// headers, tested on the host); this file is only the board's hardware:
//   D9  (OC1A) steering servo PWM      D10 (OC1B) ESC throttle PWM     (Timer1, 50 Hz)
//   D2  RC receiver steering (CH1)     D3  RC receiver throttle (CH2)  D4  mode switch (CH3)
//   (pin-change interrupts, timed with Timer1 at 0.5 us; no pulseIn)
// Timer2 ticks the millisecond clock; the AVR watchdog runs in interrupt mode (see below).
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "calibration.h"
#include "monet_core.h"

// EEPROM: bytes 0-3 the board id (erased: MONET_DEFAULT_BOARD_ID), 4-5 the last session.
#define EE_BOARD_ID ((uint32_t *)0)
#define EE_SESSION ((uint16_t *)4)

// Timer1 ticks at 2 MHz (prescaler 8): 0.5 us; TOP = 39999 is a 20 ms (50 Hz) frame.
#define T1_TOP 39999u
#define US_TO_OCR(us) ((uint16_t)((us) * 2u - 1u))  // high for OCR + 1 ticks (fast PWM)

#define RESTART_MAGIC 0x57D0u

// Survive a reset untouched (not zeroed by the C runtime).
static uint8_t mcusr_at_boot __attribute__((section(".noinit")));
static uint8_t bootloader_flags __attribute__((section(".noinit")));
static uint16_t restart_magic __attribute__((section(".noinit")));

// Runs before the C runtime initialises memory and long before setup(): keep the reset cause
// and switch the watchdog off. After a watchdog reset the AVR keeps the watchdog running at its
// shortest period (WDRF forces WDE), and an old bootloader (ATmegaBOOT) that never clears it is
// reset again and again before it reaches the sketch. This firmware never lets the watchdog
// reset the chip (interrupt mode, see ISR(WDT_vect)), and clears it here in case anything did.
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void)
{
    uint8_t r2;
    asm volatile("mov %0, r2" : "=r"(r2));  // Optiboot leaves the reset flags it cleared in r2
    mcusr_at_boot = MCUSR;
    bootloader_flags = r2;
    MCUSR = 0;
    wdt_disable();
}

static volatile uint32_t ms_now;

ISR(TIMER2_COMPA_vect)
{
    ms_now++;
}

static uint32_t now_ms(void)
{
    uint32_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = ms_now; }
    return t;
}

// RC receiver: pulse widths in Timer1 ticks, measured edge to edge by PCINT2 (port D).
#define RC_CHANNELS 3
static volatile uint16_t rc_rise[RC_CHANNELS];
static volatile uint16_t rc_ticks[RC_CHANNELS];
static volatile uint32_t rc_seen_ms[RC_CHANNELS];
static volatile uint8_t rc_seen;
static volatile uint8_t rc_pins;

ISR(PCINT2_vect)
{
    uint16_t t = TCNT1;
    uint8_t pins = PIND;
    uint8_t changed = pins ^ rc_pins;
    rc_pins = pins;
    for (uint8_t ch = 0; ch < RC_CHANNELS; ch++) {
        uint8_t mask = (uint8_t)(1u << (PD2 + ch));
        if (!(changed & mask))
            continue;
        if (pins & mask) {
            rc_rise[ch] = t;
        } else {
            uint16_t w = t >= rc_rise[ch] ? t - rc_rise[ch] : t + (T1_TOP + 1u) - rc_rise[ch];
            rc_ticks[ch] = w;
            rc_seen_ms[ch] = ms_now;
            rc_seen |= mask;
        }
    }
}

static uint16_t rc_us(uint8_t ch, uint32_t now)
{
    uint16_t ticks;
    uint32_t seen;
    uint8_t any;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        ticks = rc_ticks[ch];
        seen = rc_seen_ms[ch];
        any = rc_seen & (uint8_t)(1u << (PD2 + ch));
    }
    if (!any || now - seen > MONET_RC_TIMEOUT_MS)
        return 0;  // no pulse lately: no signal
    return (uint16_t)((ticks + 1u) / 2u);
}

// The MCU watchdog: the loop resets it every pass. If the loop hangs for 0.5 s, this
// interrupt (not a chip reset, so no bootloader ever sees WDRF) puts both outputs at neutral
// and restarts the firmware from address 0; HELLO then reports reset cause 4 (watchdog).
ISR(WDT_vect)
{
    OCR1A = US_TO_OCR(MONET_NEUTRAL_US);
    OCR1B = US_TO_OCR(MONET_NEUTRAL_US);
    restart_magic = RESTART_MAGIC;
    asm volatile("jmp 0");
}

static void watchdog_start(void)
{
    ATOMIC_BLOCK(ATOMIC_FORCEON)
    {
        wdt_reset();
        WDTCSR = _BV(WDCE) | _BV(WDE);
        WDTCSR = _BV(WDIE) | _BV(WDP2) | _BV(WDP0);  // interrupt only, 0.5 s
    }
}

static uint8_t reset_cause(void)
{
    if (restart_magic == RESTART_MAGIC) {
        restart_magic = 0;
        return MONET_RESET_WATCHDOG;
    }
    uint8_t flags = mcusr_at_boot ? mcusr_at_boot : bootloader_flags;
    if (flags & _BV(PORF))
        return MONET_RESET_POWER_ON;
    if (flags & _BV(WDRF))
        return MONET_RESET_WATCHDOG;
    if (flags & _BV(BORF))
        return MONET_RESET_BROWN_OUT;
    if (flags & _BV(EXTRF))
        return MONET_RESET_EXTERNAL;
    return MONET_RESET_SOFTWARE;  // no hardware flag: a jump to the reset vector
}

static monet_board_t board;
static uint16_t saved_session;
static uint8_t tx[MONET_TX_MAX];

static void set_outputs(uint16_t steering_us, uint16_t throttle_us)
{
    // 16-bit register writes share TEMP with the TCNT1 read in PCINT2: keep them atomic.
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        OCR1A = US_TO_OCR(steering_us);
        OCR1B = US_TO_OCR(throttle_us);
    }
}

void setup()
{
    // Outputs first: neutral pulses from the very start.
    TCCR1A = 0;
    TCCR1B = 0;
    TCNT1 = 0;
    ICR1 = T1_TOP;
    set_outputs(MONET_NEUTRAL_US, MONET_NEUTRAL_US);
    TCCR1A = _BV(COM1A1) | _BV(COM1B1) | _BV(WGM11);       // fast PWM, TOP = ICR1 (mode 14)
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);          // prescaler 8
    DDRB |= _BV(PB1) | _BV(PB2);                           // D9, D10

    // Millisecond clock: Timer2 CTC, 16 MHz / 64 / 250 = 1 kHz exactly.
    TCCR2A = _BV(WGM21);
    TCCR2B = _BV(CS22);
    OCR2A = 249;
    TIMSK2 = _BV(OCIE2A);

    // RC receiver inputs D2-D4 with pull-ups (an unplugged receiver reads as no signal).
    DDRD &= (uint8_t)~(_BV(PD2) | _BV(PD3) | _BV(PD4));
    PORTD |= _BV(PD2) | _BV(PD3) | _BV(PD4);
    rc_pins = PIND;
    PCMSK2 = _BV(PCINT18) | _BV(PCINT19) | _BV(PCINT20);
    PCIFR = _BV(PCIF2);
    PCICR |= _BV(PCIE2);

    monet_config_t cfg;
    monet_default_config(&cfg);
    uint32_t id = eeprom_read_dword(EE_BOARD_ID);
    if (id != 0xFFFFFFFFUL)
        cfg.board_id = id;
    // A session number never used before on this board (until 65536 sessions have passed).
    saved_session = (uint16_t)(eeprom_read_word(EE_SESSION) + 1u);
    eeprom_update_word(EE_SESSION, saved_session);
    Serial.begin(115200);
    monet_board_init(&board, &cfg, reset_cause(), saved_session, now_ms());
    watchdog_start();
}

void loop()
{
    wdt_reset();
    uint32_t now = now_ms();
    // Non-blocking: only what has arrived; the core assembles frames byte by byte.
    int c;
    while ((c = Serial.read()) >= 0)
        monet_board_rx(&board, (uint8_t)c, now);
    monet_board_set_rc(&board, rc_us(0, now), rc_us(1, now), rc_us(2, now));
    uint8_t n = monet_board_step(&board, now, tx);
    set_outputs(board.steering_us, board.throttle_us);
    if (n)
        Serial.write(tx, n);  // at most one HELLO and one STATUS: < 64 bytes, the TX buffer
    if (board.session != saved_session) {
        saved_session = board.session;
        eeprom_update_word(EE_SESSION, saved_session);
    }
    // Sleep until the next interrupt: the 1 ms tick, a received byte or an RC edge.
    set_sleep_mode(SLEEP_MODE_IDLE);
    sleep_mode();
}
