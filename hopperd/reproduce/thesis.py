"""The thesis' numbers that `hopperd reproduce` sets beside the project's, each with where the thesis prints it (Oehlke
2015, THESIS.md)."""

DW_HOPPING = 5.0  # [J] ΔW of the hopping run of Fig. 4.11 / Fig. 5.1
P_M_PEAK = 70.0  # [W] §5.1.1, Fig. 5.1: "the crucial peak value is the positive value of P_M ≈ 70 W"
AT_LIMIT_SHARE = 0.5  # [-] §5.1.1: the current is "most of the time at its limit of i_M = 10.5 A" (> half the run)
I_M_MAX = 10.5  # [A] Table 4.1 / Table 3.7: maximum (nominal) motor current
GRF_MAX_RIG = 60.0  # [N] §3.2.2: "Experiments show a ground reaction force of F_GRF,max ≈ 60 N for simple hopping"
STALLS = 0  # [-] Fig. 4.11(a): the simulated test bed hops steadily (every push reaches x_h+)
F_ERR_REF_3S = 214.0  # [N s] §4.1.4: "benchmark value for a system without control over three seconds"
F_ERR_REF_5S = 513.5  # [N s] Table 4.2: the benchmark run (feed-forward only), T = 5 s
# Fig. 4.13 (model I, k_P 1, k_D 0.03, k_I 33.3), Fig. 4.15 (k_P 0.5, k_D 0.03, k_I 18.75), Fig. 4.17 (model II,
# k_P 2, k_D 0.03, k_I 34): gains from the captions; F_err,int, currents and forces from §4.1.4's text: 4.13 "153.4 N,
# less than a third of the uncontrolled system", "current bigger than 60 A", "forces on the cable bigger than 2500 N";
# 4.15 "164.4 N", "i_M ≈ 50 A", "about F_dt = 2500 N"; 4.17 "151.1 N", "close to the half of the uncontrolled",
# "less than i = 30 A most of the time", "less than F = 2700 N". A value or (value, bound).
EXAMPLES = (
    (
        "fig4_13",
        {"controller.pid.k_p": 1.0, "controller.pid.k_d": 0.03},
        "k_i_critical_model1",
        {
            "k_i": 33.3,
            "f_err_int_3s": 153.4,
            "f_err_int_5s": 153.4,
            "vs_uncontrolled_5s": (1.0 / 3.0, "<"),
            "i_peak": (60.0, ">"),
            "f_cable_peak": (2500.0, ">"),
        },
    ),
    (
        "fig4_15",
        {"controller.pid.k_p": 0.5, "controller.pid.k_d": 0.03},
        "k_i_critical_model1",
        {"k_i": 18.75, "f_err_int_3s": 164.4, "f_err_int_5s": 164.4, "i_peak": 50.0, "f_cable_peak": 2500.0},
    ),
    (
        "fig4_17",
        {"controller.pid.model": "current", "controller.pid.k_p": 2.0, "controller.pid.k_d": 0.03},
        "k_i_critical_model2",
        {
            "k_i": 34.0,
            "f_err_int_3s": 151.1,
            "f_err_int_5s": 151.1,
            "vs_uncontrolled_5s": 0.5,
            "i_below_30a_share": (0.5, ">"),
            "f_cable_peak": (2700.0, "<"),
        },
    ),
)
EXAMPLE_SRC = {
    "k_i": "caption, by (4.17) / (4.19)",
    "f_err_int_3s": "read over the map's T = 3 s",
    "f_err_int_5s": "read over Table 4.2's T = 5 s",
    "vs_uncontrolled_5s": "uncontrolled as Table 4.2, 5 s",
    "i_below_30a_share": "share of PUSH below 30 A",
}
I_LOW = 30.0  # [A] Fig. 4.17's "less than i = 30 A most of the time"
OPT_F_ERR = 31.68  # [N s] §4.1.4, Fig. 4.14: the optimum of the map (Table A.2 withheld)
OPT_K_P, OPT_K_D = 2.0, 0.05  # [-], [s] §4.1.4: "the optimum point ... at k_P = 2, k_D = 0.05"
MAP_KD_FALLS = 0.03  # [s] Fig. 4.14 as quoted in the issue: the error falls with k_P in every column k_D >= 0.03,
MAP_KD_WORST = 0.01  # [s] the k_D = 0.01 column is the worst in every row,
MAP_OPT_KP_MIN, MAP_OPT_KD = 1.7, (0.03, 0.07)  # and the optimum lies at k_P >= 1.7 with k_D in 0.03-0.07
LIMITED_RATIO = 1.0  # [-] §4.1.4, Fig. 4.18: "every setup of control parameters downgrades the performance"
LIMIT_10_5 = {"sim.study_i_max": 10.5}  # [A] §4.1.4, Fig. 4.18: "the current in the system was limited to 10.5 A"
SINE_I, SINE_HZ, SINE_S = 3.5, 1.0, 10.0  # [A], [Hz], [s] Figs. 3.12/3.13: sinusoidal motor current, ten seconds
SINE_TRAVEL = 0.03  # [m] §3.2.3, Fig. 3.13: "All three cover a distance of approximately l = 0.03 m"
L_LIFTOFF, DW_LIFTOFF = 0.43, 1.0  # [m], [J] §5.1.2, Fig. 5.2(b): "A hop starts when the leg length is ≈ 0.43 m"
DW_IDEAL, DW_BED = 1.0, 5.0  # [J] §5.1.3: the ideal leg hops with ΔW = 1 J; "at least ΔW = 5 J" on the test bed
DH_REDUCTION = 0.8  # [-] §2.2.1 after (2.41): "Δh_red = 0.8 Δh(m4 = 0)" for the test bed's masses
M2 = 0.135  # [kg] Table 3.1: mass of one segment
F_DT_M = 471.0  # [N] Table 3.4, eq. (3.6): the largest drive-train force the motor makes at i_M,max

# The thesis' own alternatives to values the project ships (the `alternatives` study): where the thesis prints two
# values for one quantity, or an equation whose literal reading differs from the shipped one.
THETA_T_PRINTED = 15e-6  # [kg m^2] Table 3.8 and m-file line 25 (the maker's catalogue: 15 g cm^2 = 1.5e-6)
ETA_SPINDEL = 0.85  # [-] m-file line 35 eta_spindel, the only screw efficiency the simulation had (Table 3.9: 0.72)
MFILE_PRESET = "preset:thesis-mfile"  # m-file lines 38-43 and 87-94: the friction values the simulation ran with
# (3.24) prints the pulley end of the cable as r_p (phi - arcsin(x_h0 / 2 l1)); with the leg at rest (phi0 =
# 2 arcsin(x_h0 / 2 l1)) and the carriage at 0 that leaves r_p phi0 / 2 of slack
F_ERR_RATE_3_5 = (F_ERR_REF_5S - F_ERR_REF_3S) / 2.0  # [N s/s] the benchmark's growth over 3-5 s: 149.75
