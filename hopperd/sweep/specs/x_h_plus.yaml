# Where the bang-bang schedule switches PUSH -> FALL, x_h+ (4.1.1), against the hop rate and the
# foot clearance: the rig's actuator (ESCON, 10.5 A), ΔW = 5 J, 5 s per run. A PUSH that does not
# reach x_h+ within controller.stall_timeout ends in a stall (counted in `stalls`).
name: x_h_plus
title: "x_h+ against hop rate and clearance, the rig's 10.5 A actuator, ΔW = 5 J, 5 s"
duration: 5.0
grid:
  controller.x_h_plus: {start: 0.30, stop: 0.48, step: 0.02}
metrics: [hop_frequency, clearance, clearance_max, apex, hops, stalls, i_peak, p_m_peak, energy_per_hop]
plot:
  kind: lines
  metrics: [hop_frequency, clearance, apex, stalls]
  labels: {controller.x_h_plus: "x_h+ [m]"}
