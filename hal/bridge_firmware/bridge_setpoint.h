/* ESCON set-value scaling in integers: the ESCON Studio two-point map from milliamperes to microvolts or PWM duty. */
#ifndef BRIDGE_SETPOINT_H
#define BRIDGE_SETPOINT_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" { /* the Arduino sketch is C++ */
#endif

/* s_minus at -i_max_ma, s_plus at +i_max_ma, linear; s in uV (analog) or duty ppm (PWM) */
typedef struct {
    int32_t i_max_ma;
    int32_t s_minus;
    int32_t s_plus;
} bridge_map_t;

/* 1 if the map can be used (i_max > 0, distinct end points) */
int bridge_map_valid(const bridge_map_t *m);
/* clamp a current to +-i_max_ma */
int32_t bridge_clamp_ma(const bridge_map_t *m, int32_t i_ma);
/* set value for i_ma (clamped), rounded to the nearest unit */
int32_t bridge_map_setpoint(const bridge_map_t *m, int32_t i_ma);

#ifdef __cplusplus
}
#endif

#endif
