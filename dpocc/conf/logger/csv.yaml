csv:
  _target_: dpocc.resume.ResumableCSVLogger  # appends on resume (Lightning's CSVLogger deletes metrics.csv)
  save_dir: ${run_dir}
  name: csv
  version: ""
