"""Tests of bench_summary.py (the comparison scripts' summary), run by `tests/tools_scripts.rs`:
`python3 -m unittest discover -s tools -p 'test_*.py'`."""
import unittest

import bench_summary as s


class Summary(unittest.TestCase):
    def test_unavailable_paths_do_not_divide_by_zero(self):
        # A forced path this CPU lacks reports null (None) or 0 in every round: the crash of
        # ort_conv_compare.py on CPUs without VNNI was `spread([0.0, 0.0, 0.0])`.
        self.assertEqual(s.spread([None, None, None]), s.UNAVAILABLE)
        self.assertEqual(s.spread([0.0, 0.0]), s.UNAVAILABLE)
        self.assertEqual(s.spread([]), s.UNAVAILABLE)
        self.assertIsNone(s.best([None, 0.0]))
        self.assertIsNone(s.ratio(67.4, None))
        self.assertIsNone(s.ratio(67.4, 0.0))
        self.assertIsNone(s.ratio(None, 82.1))
        self.assertEqual(s.fmt_ratio(None), "n/a")

    def test_spread_of_measured_rounds(self):
        self.assertEqual(s.spread([50.0, 40.0, None]), "best  50.000  worst  40.000  spread 20.0 %")
        # Seconds: lower is better; the spread is relative to the best.
        self.assertEqual(s.spread([4.0, 5.0], higher_is_better=False, unit=" s"),
                         "best   4.000 s  worst   5.000 s  spread 25.0 %")

    def test_ratio_and_fastest(self):
        self.assertAlmostEqual(s.ratio(67.4, 82.1), 67.4 / 82.1)
        self.assertEqual(s.fmt_ratio(s.ratio(6.39, 4.52)), "1.41x")
        self.assertEqual(s.fastest({"f32": 6.70, "int8": 6.39, "broken": None},
                                   higher_is_better=False), "int8")
        self.assertEqual(s.fastest({"a": None}), None)
        self.assertEqual(s.fastest({"u8": 82.1, "s8": 30.0}), "u8")
        self.assertEqual(s.best([3.3, 3.56, None], higher_is_better=False), 3.3)

    def test_table_aligns_and_marks_missing(self):
        t = s.table(["config", "s/frame"], [["ours", "4.520"], ["ort int8", None]])
        self.assertEqual(t.splitlines(), [
            "config    s/frame",
            "--------  -------",
            "ours        4.520",
            "ort int8        -",
        ])


if __name__ == "__main__":
    unittest.main()
