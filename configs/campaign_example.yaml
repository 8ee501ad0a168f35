# A survey campaign for `graphmap batch configs/campaign_example.yaml --out results/campaign`.
# Every key is listed. A campaign can also be just a directory whose subdirectories are run
# directories (each holding a run.yaml): `graphmap batch runs/ --out results/campaign`, one
# pass each, with the command line's --method and --config.
#
# Paths are relative to this file's directory (or to `root`). On a cluster every worker
# reads them and writes OUT: put the runs and OUT on storage every worker can read
# and write, under the same path.
format: graphmap-campaign/1     # campaign file version (required)
name: ningbo-roof-2024          # optional, for people (the summary is titled by the file name)
root: ../sample_runs/thesis-w-pipe   # optional: run directories below are relative to this
                                # directory (default: this file's directory)
method: fg-batch                # optional: the method of every pass that does not name one
                                # (fg-batch, fg-isam2, ekf-lc, ekf-lc-scale, ekf-tc, ekf-tc-robust,
                                # ekf-tc-robust-fb); `--method` replaces it; default fg-batch
config: estimators.yaml         # optional: estimator options of every pass (format of
                                # configs/estimators.yaml; relative to this file); `--config`
                                # replaces it; default: the built-in defaults

passes:                         # required, one entry per task; the output of each goes to
                                # OUT/passes/<name>/ (a `graphmap run` output)
  - run-a-to-b                  # the short form: a run directory, named after it

  - run: run-b-to-a             # one pass: its run directory
    name: w-pipe-back           # optional: its name (letters, digits, . _ + -), unique in the
                                # campaign; default the run directory's name
    method: ekf-tc-robust-fb    # optional: this pass's method (over `method` and --method)
    config:                     # optional: estimator options of this pass, merged over `config`
      ekf:                      # (or --config) section by section, key by key; sections fg,
        smoother: rts           # online, ekf with the keys of configs/estimators.yaml. The merged
                                # file is written to OUT/configs/<name>.yaml and is what the
                                # pass's stamp and resolved_config.yaml record

  - pair: [run-a-to-b, run-b-to-a]   # both passes of one duct (A -> B and the pass back B -> A),
    name: w-pipe-two-way             # fused in one graph (`graphmap run A B`; fg-batch only)
    config:
      fg:
        lm_max_iterations: 50
