# @package model
# size=paper: the widths of dpocc/conf/model/tau.yaml, unchanged.
