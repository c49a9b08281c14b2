# @package _global_
# 4 modules: the paper's Table 1 and its published code. These are the values of
# conf/config.yaml, so this preset changes nothing.
