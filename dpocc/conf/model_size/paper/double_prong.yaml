# @package model
# size=paper: the widths of conf/model/double_prong.yaml, unchanged.
