# otm's network (otm.settings.NetworkSettings): embedding -> width 32 -> 2 residual blocks -> phi / U.
width: 32
