// Stand-in for the Teensyduino Wire (I2C) API the sketch uses (declarations only).
#pragma once
#include <stddef.h>
#include <stdint.h>

class TwoWire {
  public:
    void begin(void);
    void setClock(uint32_t frequency);
    void beginTransmission(uint8_t address);
    size_t write(uint8_t data);
    size_t write(const uint8_t *data, size_t quantity);
    uint8_t endTransmission(uint8_t sendStop = 1);
    uint8_t requestFrom(int address, int quantity);
    int read(void);
};
extern TwoWire Wire;
