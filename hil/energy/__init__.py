"""Energy-loss models of the leg's HDUs (docs/model.md §2.6–2.7).

Usage::

    from hil.energy.losses import StagePower, model_p_power, model_s_power, trajectory_energy

    stage = StagePower()                 # model P, steady-state friction, tabulated P(v) per HDU in W
    cost = T * stage(v).sum(axis=-1)     # DP stage energy in J for HDU velocities v (..., 3) m/s
    stage_s = StagePower("S")
    cost_s = T * stage_s(v, F_L).sum(axis=-1)   # model S: the caller passes the cylinder loads F_L (N)

    report = trajectory_energy(t, theta)  # sampled joint trajectory -> energies (J) per HDU and kind, powers (W)
    report.E_P, report.E_S, report.energy_P["friction"]

Modules: ``hydraulics`` (flows, Eq. 36–38 pressure drops, valve/pipe loss power), ``friction`` (LuGre, with
numba-compilable kernels for the plant), ``losses`` (model P, model S, StagePower, trajectory_energy).
"""
