# @package model
# size=paper: the widths of dpocc/conf/model/prednet.yaml, unchanged.
