# @package model
# size=paper: the widths of dpocc/conf/model/simvp.yaml, unchanged.
