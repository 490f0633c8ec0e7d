# @package model
# size=paper: the widths of conf/model/prednet.yaml, unchanged.
