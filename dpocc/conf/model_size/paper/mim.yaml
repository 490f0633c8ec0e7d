# @package model
# size=paper: the widths of conf/model/mim.yaml, unchanged.
