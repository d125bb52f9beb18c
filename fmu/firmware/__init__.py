"""The board controller as firmware: an export of the board system (docs/codegen.md).

``pm3rrr codegen`` writes, per controller variant of a study with an ``implementation:`` section,
a self-contained C99 module: ``init`` and, once per sample, ``step`` over the board's raw readings
(encoder counts, ADC codes, the sample index), computing exactly what the engine's board computes
at an instant (:func:`~pm3rrr.study.control.board.controller_step`, in the same order and the same
operations).

* :mod:`.definition` -- what a module is made of, read off the board system: its SX function,
  parameters (names, units, bounds, the study's values), memory cells, inputs and outputs;
* :mod:`.csource` -- the C header and sources of a module; :mod:`.readme` -- its README;
* :mod:`.export` -- writing the modules of a study into a folder, atomically;
* :mod:`.toolchain` -- compiling a module (host gcc, arm-none-eabi, arm-linux-gnueabihf) and
  reading its size and worst-case stack;
* :mod:`.sil` -- the software-in-the-loop run: the engine's own board loop with the module's C
  called in place of the board's controller;
* :mod:`.emulation` -- a module on a recorded input sequence, natively and its ARM build under
  qemu-user;
* :mod:`.verify` -- ``--verify``: those checks on the study's boards, with the figures;
  :mod:`.generate` -- the command's one call.
"""
