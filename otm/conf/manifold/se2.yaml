# SE(2) as (x, y, theta) with the paper's product metric R^2 x S1.
name: se2
