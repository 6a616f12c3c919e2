// Stand-in for the WDT_T4 watchdog API the sketch uses (declarations only).
#pragma once

enum WDT_DEV { WDT1, WDT2 };
struct WDT_timings_t {
    double timeout = 1;
};
template <WDT_DEV N> class WDT_T4 {
  public:
    void begin(WDT_timings_t config);
    void feed(void);
};
