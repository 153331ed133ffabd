"""The application floor: the ``main`` and ``cli`` behind every script in ``scripts/``.

Each module joins library floors for one command and owns its command line; the script in
``scripts/`` only calls its ``cli``, which runs through :func:`autoloop.utils.cli.run_cli` (exit
codes, the backend line, an error as one line). Notebooks call the library floors directly, or
an application's ``main(config)``.

| script                 | module                          |
|------------------------|---------------------------------|
| make_synthetic.py      | ``apps.make_synthetic``         |
| precompute_loops.py    | ``apps.precompute_loops``       |
| finetune.py            | ``apps.finetune``               |
| plot_training.py       | ``apps.plot_training``          |
| plot_curriculum.py     | ``apps.plot_curriculum``        |
| run_vo.py              | ``apps.run_vo``                 |
| eval.py                | ``apps.evaluate``               |
| ablate.py              | ``apps.ablate``                 |
| demo.py (make demo)    | ``apps.demo``                   |
| bench.py               | ``apps.bench``                  |
"""
