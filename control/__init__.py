"""The functional core: calibration, state estimation, VMC laws, schedules, PID, safety checks (no I/O, no clock).

Modules: `params` (config structs), `calibration`, `estimator`, `laws` (pure equations),
`controller` (schedule, PID, I²t state machines), `safety` (fault codes and checks), `core`
(`ControlCore`, the per-tick pipeline).
"""
