# Reference vehicle: passenger car in first gear (Lagerberg 2004, Table A.1;
# SPEC.md section 1). SI units throughout.
name: reference_car
notes: Lagerberg 2004 Table A.1, first gear; torque limits are this project's choice.
J_m: 0.3                # engine flywheel inertia (kg m^2)
J_l: 140.0              # wheels + vehicle mass as rotating inertia (kg m^2)
b_m: 0.0                # engine viscous friction (Nm/(rad/s))
b_l: 0.0                # wheel-side viscous friction (Nm/(rad/s))
k: 10000.0              # shaft stiffness (Nm/rad)
c: 120.0                # shaft damping (Nm/(rad/s))
i: 12.0                 # total gear ratio theta_m/theta_1 (-)
alpha: 0.029            # HALF the backlash gap (rad, load side)
tau_eng: 0.1            # engine torque time constant (s)
L_e: 0.01               # engine torque delay (s)
r_wheel: 0.33           # wheel radius (m)
T_m_min: -50.0          # delivered engine torque lower limit (Nm)
T_m_max: 200.0          # delivered engine torque upper limit (Nm)
u_min: -500.0           # requested torque lower bound, 10 * T_m_min (Nm)
engine_teeth: 60        # engine tooth wheel: teeth incl. missing (-)
engine_missing_teeth: 2 # missing teeth of the engine wheel (-)
wheel_teeth: 48         # ABS wheel teeth (-)
pulse_timer_resolution: 2.0e-6  # edge time-stamp resolution (s)
