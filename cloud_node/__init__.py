"""The Cloud: KFLN, outer PID loops, MPC, controller buffer Bc, and the LQG baselines."""
