"""Tests of ort_model_compare.py's summary (no onnxruntime needed), run by
`tests/tools_scripts.rs`."""
import unittest

import ort_model_compare as m


class ModelSummary(unittest.TestCase):
    def res(self):
        return {
            "onnxruntime f32 @1": {"threads": 1, "rounds": [[6.9, 6.7], [6.8, 7.0]]},
            "onnxruntime int8 @1": {"threads": 1, "rounds": [[6.5, 6.39], [6.6, 6.45]]},
            "onnxruntime f32 @2": {"threads": 2, "rounds": [[3.3, 3.4], [3.35, 3.5]]},
            "onnxruntime int8 @2": {"threads": 2, "rounds": [[3.6, 3.56], [3.7, 3.58]]},
            "engine int8 @1": {"threads": 1, "rounds": [[4.6, 4.52], [4.55, 4.7]]},
            "engine int8 @2": {"threads": 2, "rounds": [[2.5, 2.45], [2.48, 2.6]]},
        }

    def test_ratios_against_the_fastest_onnxruntime_configuration(self):
        text, out = m.summarize(self.res(), [1, 2])
        self.assertEqual(out["ratios"]["1"]["onnxruntime_fastest"], "onnxruntime int8 @1")
        self.assertAlmostEqual(out["ratios"]["1"]["engine_speedup"], 6.39 / 4.52)
        self.assertEqual(out["ratios"]["2"]["onnxruntime_fastest"], "onnxruntime f32 @2")
        self.assertAlmostEqual(out["ratios"]["2"]["engine_speedup"], 3.3 / 2.45)
        self.assertAlmostEqual(out["ratios"]["engine_scaling_2"], 4.52 / 2.45)
        self.assertIn("1 thread: onnxruntime's fastest (onnxruntime int8 @1) / engine = 1.41x "
                      "(> 1: the engine is faster)", text)
        self.assertEqual(out["configs"]["engine int8 @1"]["round_best_s"], [4.52, 4.55])
        self.assertAlmostEqual(out["configs"]["engine int8 @1"]["median_s"], 4.575)

    def test_a_configuration_that_failed_is_reported_not_divided_by(self):
        res = self.res()
        res["engine int8 @2"] = {"threads": 2, "rounds": [None, None],
                                 "error": "--threads 2: this engine runs on one thread"}
        text, out = m.summarize(res, [1, 2])
        self.assertIsNone(out["ratios"]["2"]["engine_speedup"])
        self.assertIsNone(out["ratios"]["engine_scaling_2"])
        self.assertIn("2 threads: onnxruntime's fastest (onnxruntime f32 @2) / engine = n/a", text)
        self.assertIn("this engine runs on one thread", text)
        self.assertIsNone(out["configs"]["engine int8 @2"]["best_s"])


if __name__ == "__main__":
    unittest.main()
