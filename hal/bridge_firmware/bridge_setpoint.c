/* ESCON set-value scaling in integers: the ESCON Studio two-point map from milliamperes to microvolts or PWM duty. */
#include "bridge_setpoint.h"

int bridge_map_valid(const bridge_map_t *m)
{
    return m->i_max_ma > 0 && m->s_minus != m->s_plus;
}

int32_t bridge_clamp_ma(const bridge_map_t *m, int32_t i_ma)
{
    if (i_ma > m->i_max_ma)
        return m->i_max_ma;
    if (i_ma < -m->i_max_ma)
        return -m->i_max_ma;
    return i_ma;
}

int32_t bridge_map_setpoint(const bridge_map_t *m, int32_t i_ma)
{
    /* s = s_minus + (i + i_max)(s_plus - s_minus) / (2 i_max), rounded half away from zero */
    int64_t num = ((int64_t)bridge_clamp_ma(m, i_ma) + m->i_max_ma) * ((int64_t)m->s_plus - m->s_minus);
    int64_t den = 2 * (int64_t)m->i_max_ma;
    int64_t q = (num >= 0 ? num + den / 2 : num - den / 2) / den;
    return (int32_t)(m->s_minus + q);
}
