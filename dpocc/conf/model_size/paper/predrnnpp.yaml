# @package model
# size=paper: the widths of conf/model/predrnnpp.yaml, unchanged.
