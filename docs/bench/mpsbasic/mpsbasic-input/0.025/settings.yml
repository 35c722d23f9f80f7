dim: 2
particleDistance: 0.025
dt: 0.001
endTime: 0.043500000000000004
outputPeriod: 0.43500000000000005
cflCondition: 0.5
numPhysicalCores: 1
domainMin: [-0.125, -0.125, 0.0]
domainMax: [1.1500000000000001, 1.3250000000000002, 0.0]
defaultDensity: 1000.0
kinematicViscosity: 1e-06
xyz-input: true
gravity: [0.0, -9.8, 0.0]
surfaceDetection-numberDensity-threshold: 0.97
surfaceDetection-particleDistribution: false
surfaceDetection-particleDistribution-threshold: 1.0
pressureCalculationMethod: Implicit
compressibility: 4.5e-10
relaxationCoefficientForPressure: 0.2
soundSpeed: 17.1
collisionDistanceRatio: 0.5
coefficientOfRestitution: 0.2
radiusRatioForNumberDensity: 2.1
radiusRatioForGradient: 2.1
radiusRatioForLaplacian: 2.1
particlesPath: ./input.prof
outputVtkInBinary: true
