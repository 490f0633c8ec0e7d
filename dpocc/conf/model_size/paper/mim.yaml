# @package model
# size=paper: the widths of dpocc/conf/model/mim.yaml, unchanged.
