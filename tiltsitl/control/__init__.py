"""The paper's controllers: outer loops (eqs. 15, 22-23), ESO-PD inner loops (16-20, 24-28), baseline PID."""
