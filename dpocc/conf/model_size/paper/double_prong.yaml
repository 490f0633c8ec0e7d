# @package model
# size=paper: the widths of dpocc/conf/model/double_prong.yaml, unchanged.
