# @package model
# size=paper: the widths of dpocc/conf/model/predrnnpp.yaml, unchanged.
