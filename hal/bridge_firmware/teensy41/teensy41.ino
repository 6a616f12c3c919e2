// Teensy 4.x board for the DAQ-bridge firmware core: pin map, calibrated ADC, PWM/DAC set value, enable/Ready, I2C, USB serial.
//
// Build (Teensyduino / arduino-cli, the core is an Arduino library in the folder above):
//   arduino-cli compile --fqbn teensy:avr:teensy41 --library hal/bridge_firmware hal/bridge_firmware/teensy41
// Wiring and ESCON Studio settings: docs/wiring.md. The pin numbers below are that page's table.

#include <Arduino.h>
#include <Wire.h>

#include "bridge_board.h"
#include "bridge_core.h"

#ifndef BRIDGE_TEENSY_WDT
#define BRIDGE_TEENSY_WDT 1  // MCU watchdog: a hung firmware resets the board, and a reset board leaves enable low
#endif
#if BRIDGE_TEENSY_WDT
#include <Watchdog_t4.h>  // WDT_T4, shipped with Teensyduino
#endif

// ------------------------------------------------------------------ pin map (docs/wiring.md)
static const int PIN_SET_PWM = 2;   // -> 5 V buffer -> ESCON DigIN1 (PWM set value)
static const int PIN_ENABLE = 3;    // -> 5 V buffer -> ESCON DigIN2 (enable), pulled down: low while reset
static const int PIN_READY = 4;     // <- ESCON DigOUT3 (Ready, transistor output), 10 k pull-up to 3.3 V
static const int PIN_DAC_CS = 10;   // optional SPI DAC for the analog set value (BRIDGE_TEENSY_SPI_DAC)
static const int ADC_PIN[BRIDGE_ADC_COUNT] = {
    A0,  // foot potentiometer (0...5 V, divider 12 k / 22 k)
    A1,  // drive-train load-cell amplifier (0...5 V, divider 12 k / 22 k)
    A2,  // ground-reaction load-cell amplifier (0...5 V, divider 12 k / 22 k)
    A3,  // ESCON AnOUT1 monitor (-4...+4 V, shifted to 1.65 V + 0.4 x u)
    A6,  // second carriage potentiometer, series-elastic layout (0...5 V, divider 12 k / 22 k)
};
// uV at the signal = counts * num / den + offset (12-bit ADC, 3.3 V reference, the front ends above)
struct AdcCal { int64_t num, den, offset_uv; };
static const AdcCal ADC_CAL[BRIDGE_ADC_COUNT] = {
    {3300000LL * 34, 4096LL * 22, 0},
    {3300000LL * 34, 4096LL * 22, 0},
    {3300000LL * 34, 4096LL * 22, 0},
    {3300000LL * 5, 4096LL * 2, -4125000},  // u = (u_adc - 1.65 V) / 0.4
    {3300000LL * 34, 4096LL * 22, 0},
};
static const uint16_t CHANNELS = 0;  // BRIDGE_CH_POT_C2 when the second pot is wired (series-elastic layout)
static const uint32_t PWM_BITS = 12;

#ifdef BRIDGE_TEENSY_SPI_DAC
// Your DAC's driver (docs/wiring.md, "Analog set value"): the ESCON AnIN1 voltage in uV, -10...+10 V.
void bridge_teensy_dac_write_uv(int32_t uv);
#endif

static bridge_t bridge;
static uint32_t pwm_hz_now = 0;
#if BRIDGE_TEENSY_WDT
static WDT_T4<WDT1> wdt;
#endif

// ------------------------------------------------------------------ the board interface
extern "C" {

uint32_t board_micros(void) { return micros(); }

int32_t board_adc_read_uv(int channel)
{
    const AdcCal &c = ADC_CAL[channel];
    return (int32_t)((int64_t)analogRead(ADC_PIN[channel]) * c.num / c.den + c.offset_uv);
}

int board_setpoint_supported(int mode)
{
#ifdef BRIDGE_TEENSY_SPI_DAC
    return mode == BRIDGE_SETPOINT_ANALOG || mode == BRIDGE_SETPOINT_PWM;
#else
    return mode == BRIDGE_SETPOINT_PWM;  // no DAC on the Teensy 4.x: the analog set value needs the SPI DAC option
#endif
}

void board_setpoint_analog_uv(int32_t uv)
{
#ifdef BRIDGE_TEENSY_SPI_DAC
    bridge_teensy_dac_write_uv(uv);  // your DAC's driver (docs/wiring.md, "Analog set value")
#else
    (void)uv;
#endif
}

void board_setpoint_pwm(uint32_t duty_ppm, uint32_t hz)
{
    if (hz != pwm_hz_now) {
        analogWriteFrequency(PIN_SET_PWM, (float)hz);
        pwm_hz_now = hz;
    }
    analogWrite(PIN_SET_PWM, (int)(((uint64_t)duty_ppm << PWM_BITS) / 1000000u));
}

void board_setpoint_off(void)
{
    analogWrite(PIN_SET_PWM, 0);  // pin low: no PWM at all
#ifdef BRIDGE_TEENSY_SPI_DAC
    bridge_teensy_dac_write_uv(0);
#endif
}

void board_enable_write(int on) { digitalWriteFast(PIN_ENABLE, on ? HIGH : LOW); }

// Ready: the ESCON's output transistor conducts (pin pulled low) while the drive is ready, so a
// broken wire reads "not ready" (docs/wiring.md, ESCON Studio: DigOUT3 = Ready, polarity set to match).
int board_ready_read(void) { return digitalReadFast(PIN_READY) == LOW; }

int32_t board_encoder_read(void) { return 0; }
uint16_t board_channels(void) { return CHANNELS; }

int board_i2c_write(uint8_t addr, const uint8_t *data, size_t n)
{
    Wire.beginTransmission(addr);
    Wire.write(data, n);
    return Wire.endTransmission() != 0;
}

int board_i2c_read_reg(uint8_t addr, uint8_t reg, uint8_t *data, size_t n)
{
    Wire.beginTransmission(addr);
    Wire.write(reg);
    if (Wire.endTransmission(false) != 0)
        return -1;
    if (Wire.requestFrom((int)addr, (int)n) != (int)n)
        return -1;
    for (size_t i = 0; i < n; i++)
        data[i] = (uint8_t)Wire.read();
    return 0;
}

size_t board_serial_read(uint8_t *buf, size_t max)
{
    int n = Serial.available();
    if (n <= 0)
        return 0;
    if ((size_t)n > max)
        n = (int)max;
    return Serial.readBytes((char *)buf, (size_t)n);
}

size_t board_serial_write(const uint8_t *buf, size_t n)
{
    int room = Serial.availableForWrite();  // never block: a host that does not read loses frames
    if (room <= 0)
        return 0;
    if ((size_t)room < n)
        n = (size_t)room;
    return Serial.write(buf, n);
}

}  // extern "C"

// ------------------------------------------------------------------ setup and loop
void setup()
{
    pinMode(PIN_ENABLE, OUTPUT);
    digitalWriteFast(PIN_ENABLE, LOW);  // first thing: the drive stays disabled
    pinMode(PIN_SET_PWM, OUTPUT);
    analogWriteResolution(PWM_BITS);
    analogWrite(PIN_SET_PWM, 0);
    pinMode(PIN_READY, INPUT_PULLUP);
    pinMode(PIN_DAC_CS, OUTPUT);
    digitalWriteFast(PIN_DAC_CS, HIGH);
    analogReadResolution(12);
    analogReadAveraging(4);
    Wire.begin();
    Wire.setClock(400000);
    Serial.begin(2000000);  // USB CDC: the rate is nominal, the link runs at USB speed
#if BRIDGE_TEENSY_WDT
    WDT_timings_t config;
    config.timeout = 0.1;  // [s] no loop() pass for this long resets the board
    wdt.begin(config);
#endif
    bridge_init(&bridge, micros());
}

void loop()
{
    bridge_poll(&bridge, micros());
#if BRIDGE_TEENSY_WDT
    wdt.feed();
#endif
}
