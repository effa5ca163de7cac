import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "third_party_model"


def test_example_model_runs_through_vatools(tmp_path):
    # install the example package's metadata into a throwaway target and evaluate it through its entry point
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "-q",
                    "--target", str(tmp_path / "site"), str(EXAMPLE)], check=True, capture_output=True)
    code = (f"import sys; sys.path.insert(0, {str(tmp_path / 'site')!r}); import vatools; "
            "r = vatools.evaluate('my_wam', 'synthetic', dataset_options={'scenes': 3}); "
            "print(r.summary['model']['distribution'], r.value('l2_at_1s'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == "my-wam" and float(out[1]) > 0
