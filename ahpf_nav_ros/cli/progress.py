"""Progress of a training run: one bar per waypoint with an ETA, or plain lines.

On a terminal every waypoint gets a ``tqdm`` bar (stages done of :func:`stages`, elapsed
time and the estimate of what is left) and log lines are printed above the bars. Off a
terminal (CI, a log file) the log lines are printed as they come, plus one line per stage
with the same estimate.
"""

import sys
import time


class Progress:
    """Render training progress events (see ``pipeline.train_workspace``).

    Parameters
    ----------
    ids : list of int
        Waypoints being trained, in the order of their bars.
    stream : file, optional
        Where to write (default ``sys.stderr``).
    bars : bool, optional
        Force bars on or off (default: on when ``stream`` is a terminal).
    """

    def __init__(self, ids, stream=None, bars=None):
        self.stream = stream or sys.stderr
        self.bars = self.stream.isatty() if bars is None else bars
        self._start = {}
        self._bars = {}
        if self.bars:
            from tqdm import tqdm

            for position, wid in enumerate(ids):
                self._bars[wid] = tqdm(total=1, desc=f'waypoint {wid}', position=position,
                                       file=self.stream, leave=True, dynamic_ncols=True,
                                       bar_format='{desc}: {percentage:3.0f}%|{bar}| '
                                                  '{n_fmt}/{total_fmt} [{elapsed}<{remaining}]'
                                                  ' {postfix}')

    def log(self, message):
        """A log line, printed above the bars."""
        if self.bars:
            from tqdm import tqdm

            tqdm.write(message, file=self.stream)
        else:
            print(message, file=self.stream, flush=True)

    def update(self, event):
        """A progress event ``{wid, done, total, text}``."""
        wid, done, total = event['wid'], int(event['done']), int(event['total'])
        now = time.monotonic()
        start = self._start.setdefault(wid, now)
        if wid in self._bars:
            bar = self._bars[wid]
            bar.total = total
            bar.n = done
            bar.set_postfix_str(event.get('text', ''), refresh=False)
            bar.refresh()
            return
        if done == 0:
            return
        elapsed = now - start
        left = elapsed / done * (total - done)
        eta = f', about {left:.0f} s left' if done < total else ''
        print(f'[waypoint {wid}] {done}/{total} stages ({event.get("text", "")}), '
              f'{elapsed:.0f} s{eta}', file=self.stream, flush=True)

    def close(self):
        """Finish the bars."""
        for bar in self._bars.values():
            bar.close()
