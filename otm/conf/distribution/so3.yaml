# Paper, SO(3): P = [[cos U, sin U, 0], [0, 0, 1], [sin U, -cos U, 0]],
#               Q = [[-cos U, -sin U, 0], [-sin U, cos U, 0], [0, 0, -1]],  U ~ Uniform[0, 2pi).
# Both are uniform on a closed geodesic: exp_B(-U e_z) = B Rz(-U), with base B given as a
# rotation vector: P's base rotates by -pi/2 about x, Q's base by pi about y.
source:
  kind: loop
  base: [-1.5707963267948966, 0.0, 0.0]
  direction: [0.0, 0.0, -1.0]
  period: 6.283185307179586
target:
  kind: loop
  base: [0.0, 3.141592653589793, 0.0]
  direction: [0.0, 0.0, -1.0]
  period: 6.283185307179586
