from pansharp_cli.metrics.plot import labels


def test_bars_are_labelled_by_the_shortest_distinguishing_path():
    assert labels(["fused/gs/t1.tif", "fused/hcs/t1.tif", "fused/hcs/t2.tif"]) == ["gs/t1.tif", "hcs/t1.tif",
                                                                                  "hcs/t2.tif"]
    assert labels(["a/x.tif", "b/y.tif"]) == ["x.tif", "y.tif"]
    assert labels(["/deliveries/2026/scene-with-a-very-long-name-indeed.tif"]) == ["…a-very-long-name-indeed.tif"]
