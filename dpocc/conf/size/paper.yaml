# The paper's widths (the default): each network as dpocc/conf/model/<model>.yaml builds it
# (README, "Models": 1.9M, 1.2M, 1.6M and 6.9M parameters).
name: paper
