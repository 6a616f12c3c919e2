# The thesis' PID map again with the current limited to 10.5 A (§4.2): F_err,int (4.12) over the
# force PID's k_P x k_D, k_I by model I (4.17), ΔW = 5 J, 3 s. The study mode with
# sim.study_i_max = 10.5: an ideal current source clamped at the rig supply's 10.5 A, so this map
# and pid_map differ in the current limit only. The reference cell is the run without the PID.
name: pid_map_limited
title: "F_err,int over k_P x k_D (k_I by 4.17), ΔW = 5 J, 3 s, current limited to 10.5 A"
duration: 3.0
seeds: same  # every cell sees the same sensor noise: the map shows the gains, not the noise
base:
  sim.actuator: ideal_unlimited
  controller.delta_w: 5.0
  controller.pid.enabled: true
  sim.study_i_max: 10.5  # the one limit left: the command clamped to the rig supply's 10.5 A
grid:
  controller.pid.k_p: {start: 0.1, stop: 1.9, step: 0.2}
  controller.pid.k_d: {start: 0.01, stop: 0.19, step: 0.02}
derived:
  controller.pid.k_i: k_i_critical_model1
reference:
  without PID: {controller.pid.enabled: false}
metrics: [f_err_int, hops, apex, clearance, i_peak, p_m_peak, p_m_mean, f_cable_peak, stalls]
plot:
  metric: f_err_int
  log: true
  labels: {controller.pid.k_p: "k_P [-]", controller.pid.k_d: "k_D [s]"}
